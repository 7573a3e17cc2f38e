//! Shared code of the operations subcommands (`record`, `report`, `replay`, `check-config`): the on-disk encoding
//! of urcem frames in MCAP, a reader of recordings that tolerates a truncated tail, the robot model used for the
//! 3D view. (The systemd notifier every binary uses is `shm_types::sd_notify`.)

pub mod codec;
pub mod kin;
pub mod metrics;
pub mod reader;
