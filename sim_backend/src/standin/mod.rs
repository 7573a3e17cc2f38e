//! The UR5e stand-in: RTDE, dashboard and script servers, the simulated arm and the simulated mocap stream.
//!
//! - [`arm`]: six simulated joints at the controller's 500 Hz with a UR controller's state machines.
//! - [`clock`]: the controller tick, CLOCK_MONOTONIC and the absolute-deadline timer.
//! - [`faults`]: robot-side fault injection for tests (`urcem-sim --fault-port`).
//! - [`gripper`]: the Robotiq Hand-E behind the URCap's gripper socket (63352) and the parts it picks.
//! - [`program`]: the interface between the controller and the programs it runs (urcem's control program, ur_rtde's
//!   control script, `external_control`); [`script`] picks which program an uploaded text is.

pub mod arm;
pub mod clock;
pub mod controller;
pub(crate) mod dashboard;
pub(crate) mod external_control;
pub(crate) mod fault_state;
pub mod faults;
pub mod gripper;
pub(crate) mod hand_e;
pub mod mocap;
pub mod model;
pub(crate) mod motion;
pub mod program;
pub mod rng;
pub(crate) mod rtde_server;
/// The limits of the RTDE server: package size, recipes, the rate and length of its log lines about clients.
pub mod rtde_limits {
    pub use super::rtde_server::{
        LOG_BURST, LOG_TEXT_MAX, LOG_WINDOW, MAX_CLIENT_PACKAGE, MAX_RECIPES,
    };
}
pub mod script;
pub mod server;
pub mod sim;
pub mod truthpub;
pub(crate) mod ur_rtde;
pub(crate) mod urcem_control;
pub mod worldmodel;

#[cfg(test)]
mod tests {
    use std::collections::{BTreeMap, BTreeSet};

    /// The stand-in's files each file's code names (`super::x` or `crate::standin::x`, outside comments and its
    /// test module).
    fn import_graph() -> BTreeMap<String, BTreeSet<String>> {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src/standin");
        let mut files = BTreeMap::new();
        for e in std::fs::read_dir(&dir).expect("src/standin") {
            let path = e.expect("dir entry").path();
            let Some(stem) = path.file_stem().and_then(|s| s.to_str()) else {
                continue;
            };
            if path.extension().is_some_and(|x| x == "rs") && stem != "mod" {
                files.insert(
                    stem.to_string(),
                    std::fs::read_to_string(&path).expect("source"),
                );
            }
        }
        let names: BTreeSet<String> = files.keys().cloned().collect();
        let mut graph = BTreeMap::new();
        for (name, text) in &files {
            let code = text.split("#[cfg(test)]\nmod tests").next().unwrap_or("");
            let mut deps = BTreeSet::new();
            for line in code.lines() {
                let line = line.split("//").next().unwrap_or("");
                for prefix in ["super::", "crate::standin::"] {
                    for (i, _) in line.match_indices(prefix) {
                        let rest = &line[i + prefix.len()..];
                        let group = match rest.strip_prefix('{') {
                            Some(g) => g.split('}').next().unwrap_or(""),
                            None => rest,
                        };
                        for item in group.split(',') {
                            let m: String = item
                                .trim()
                                .chars()
                                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                                .collect();
                            if names.contains(&m) && m != *name {
                                deps.insert(m);
                            }
                        }
                    }
                }
            }
            graph.insert(name.clone(), deps);
        }
        graph
    }

    #[test]
    fn no_two_files_of_the_stand_in_import_each_other_in_a_circle() {
        let graph = import_graph();
        assert!(graph.len() > 10, "read the stand-in's files: {graph:?}");
        assert!(
            graph["controller"].contains("program") && graph["script"].contains("ur_rtde"),
            "the graph sees imports: {graph:?}"
        );
        // Depth-first search; a file met again while still on the path closes a circle.
        fn visit<'a>(
            g: &'a BTreeMap<String, BTreeSet<String>>,
            at: &'a str,
            path: &mut Vec<&'a str>,
            done: &mut BTreeSet<&'a str>,
        ) -> Option<Vec<String>> {
            if let Some(k) = path.iter().position(|p| *p == at) {
                let mut circle: Vec<String> = path[k..].iter().map(|s| s.to_string()).collect();
                circle.push(at.to_string());
                return Some(circle);
            }
            if !done.insert(at) {
                return None;
            }
            path.push(at);
            for next in &g[at] {
                if let Some(c) = visit(g, next, path, done) {
                    return Some(c);
                }
            }
            path.pop();
            None
        }
        let mut done = BTreeSet::new();
        for start in graph.keys() {
            if let Some(circle) = visit(&graph, start, &mut Vec::new(), &mut done) {
                panic!(
                    "files import each other in a circle: {}",
                    circle.join(" -> ")
                );
            }
        }
        // The programs depend on the interface, never on the controller that runs them.
        for program in ["ur_rtde", "external_control", "urcem_control"] {
            assert!(
                graph[program].contains("program") && !graph[program].contains("controller"),
                "{program}: {:?}",
                graph[program]
            );
        }
        assert!(
            !["ur_rtde", "external_control", "urcem_control", "script"]
                .iter()
                .any(|p| graph["controller"].contains(*p)),
            "the controller names a program: {:?}",
            graph["controller"]
        );
    }
}
