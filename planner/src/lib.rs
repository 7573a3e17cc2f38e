//! The CEM planner (ARCHITECTURE.md, "The planner process" and "Optimizers"): Bernstein-polynomial joint trajectories,
//! the cross-entropy method over the world model of `sim_backend`, composable cost terms, warm-started MPC ticks; iCEM
//! and MPPI behind the same interface ([`optim::Optimizer`]) for comparisons; [`node::PlannerNode`], the planner
//! process's whole tick as a pure step.
// Index loops mirror the equations (c_i, B_{i,n}, Σ_ij); iterator chains would hide them.
#![allow(clippy::needless_range_loop)]
#![forbid(unsafe_code)]

pub mod bernstein;
pub mod cem;
pub mod client;
pub mod config;
pub mod cost;
pub mod icem;
pub mod mppi;
pub mod node;
pub mod offline;
pub mod optim;
pub mod planner;
pub mod prediction;

pub use crate::node::{NoSegment, NodeConfig, NodeTick, PlannerNode, SegmentKind};
pub use crate::optim::{Method, Sampler};
pub use crate::planner::{Intrusion, Overrides, Plan, PlanState, Planner, PlannerError};
