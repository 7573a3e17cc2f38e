//! `urcem check-config FILE...`: validates config files before a start, with the same typed loaders the processes
//! use (`rt_loop::config::ServoConfig`, `drivers::mocap::MocapConfig`, the planner's `PlannerConfig`,
//! `sim_backend::world::Scene`). Prints `OK` or the error (file, key, allowed range) per file; exits 1 if any fails.

use std::path::{Path, PathBuf};

/// Arguments of `urcem check-config`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Config files: servo, planner, mocap or scene TOML (the kind is detected from the keys).
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Check every file as this kind instead of detecting it.
    #[arg(long, value_enum)]
    pub kind: Option<Kind>,
}

/// What a config file configures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Kind {
    /// `urcem-servo` (rt_loop): `[robot] host`, `[servo]`, `[limits]`, `[realtime]`.
    Servo,
    /// `urcem-planner`: top-level `scene = "..."`.
    Planner,
    /// `urcem-mocap`: top-level `source`, `[natnet]` / `[vrpn]`, `[[bodies]]`.
    Mocap,
    /// A scene (world model, stand-in): `[robot] urdf`, `[[obstacles]]`, `[[goals]]`.
    Scene,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::Servo => "servo config",
            Kind::Planner => "planner config",
            Kind::Mocap => "mocap config",
            Kind::Scene => "scene",
        }
    }
}

/// Detects the kind of a config from its top-level keys.
pub fn detect(file: &Path, text: &str) -> Result<Kind, String> {
    let table: toml::Table =
        shm_types::config_error::parse_toml(Some(file), text).map_err(|e| e.to_string())?;
    let robot = table.get("robot").and_then(|v| v.as_table());
    if robot.is_some_and(|r| r.contains_key("urdf"))
        || table.contains_key("obstacles")
        || table.contains_key("goals")
    {
        return Ok(Kind::Scene);
    }
    if table.contains_key("servo")
        || robot.is_some_and(|r| r.contains_key("host"))
        || table.contains_key("realtime")
    {
        return Ok(Kind::Servo);
    }
    if table.contains_key("source") || table.contains_key("natnet") || table.contains_key("vrpn") {
        return Ok(Kind::Mocap);
    }
    if table.contains_key("scene") {
        return Ok(Kind::Planner);
    }
    Err(format!(
        "{}: cannot tell which config this is (expected a servo config with [servo]/[robot] host, a planner \
         config with scene = ..., a mocap config with source = ..., or a scene with [robot] urdf); pass --kind",
        file.display()
    ))
}

/// Every goal of the scene reachable within its tolerances keeping the safety distance (the planner refuses the
/// scene otherwise), named with its file.
fn goals_reachable(scene: &sim_backend::world::Scene) -> Result<(), String> {
    let world = sim_backend::world::WorldModel::new(scene);
    sim_backend::world::reach::check_scene_goals(scene, &world)
        .map_err(|e| format!("{}: {e}", scene.path.display()))
}

/// Checks one file as `kind` with its owner's loader; the error names the file, the key and the allowed range.
pub fn check(file: &Path, kind: Kind) -> Result<(), String> {
    match kind {
        Kind::Servo => rt_loop::config::ServoConfig::load(file)
            .map(|_| ())
            .map_err(|e| e.to_string()),
        Kind::Mocap => drivers::mocap::MocapConfig::load(file)
            .map(|_| ())
            .map_err(|e| e.to_string()),
        Kind::Scene => sim_backend::world::Scene::load(file)
            .map_err(|e| e.to_string())
            .and_then(|s| goals_reachable(&s)),
        Kind::Planner => {
            let cfg = planner::config::PlannerConfig::load(file).map_err(|e| e.to_string())?;
            sim_backend::world::Scene::load(&cfg.scene)
                .map_err(|e| e.to_string())
                .and_then(|s| goals_reachable(&s))
                .map_err(|e| format!("{}: key `scene`: {e}", file.display()))
        }
    }
}

/// Checks every file; returns (file, kind, result) per file.
pub fn check_all(
    files: &[PathBuf],
    kind: Option<Kind>,
) -> Vec<(PathBuf, Option<Kind>, Result<(), String>)> {
    files
        .iter()
        .map(|f| {
            let k = match kind {
                Some(k) => Ok(k),
                None => shm_types::config_error::read(f)
                    .map_err(|e| e.to_string())
                    .and_then(|text| detect(f, &text)),
            };
            match k {
                Ok(k) => (f.clone(), Some(k), check(f, k)),
                Err(e) => (f.clone(), None, Err(e)),
            }
        })
        .collect()
}

/// `urcem check-config`.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let results = check_all(&args.files, args.kind);
    let mut failed = 0;
    for (file, kind, r) in &results {
        let what = kind.map(Kind::name).unwrap_or("config");
        match r {
            Ok(()) => println!("OK    {} ({what})", file.display()),
            Err(e) => {
                failed += 1;
                println!("FAIL  {} ({what}): {e}", file.display());
            }
        }
    }
    if failed > 0 {
        println!("{failed} of {} files failed", results.len());
        Ok(1)
    } else {
        Ok(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo(p: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(p)
    }

    #[test]
    fn shipped_configs_are_detected_and_valid() {
        for (f, k) in [
            ("config/servo.toml", Kind::Servo),
            ("config/servo-sim.toml", Kind::Servo),
            ("config/mocap.toml", Kind::Mocap),
            ("config/planner-sim.toml", Kind::Planner),
            ("config/scenes/collision_avoidance.toml", Kind::Scene),
            ("config/scenes/push.toml", Kind::Scene),
        ] {
            let path = repo(f);
            let text = std::fs::read_to_string(&path).unwrap();
            assert_eq!(detect(&path, &text), Ok(k), "{f}");
            assert_eq!(check(&path, k), Ok(()), "{f}");
        }
    }

    #[test]
    fn every_shipped_scene_has_reachable_goals_and_an_unreachable_goal_is_named() {
        let dir = repo("config/scenes");
        for e in std::fs::read_dir(&dir).unwrap() {
            let path = e.unwrap().path();
            if path.extension().is_some_and(|x| x == "toml") {
                assert_eq!(check(&path, Kind::Scene), Ok(()), "{}", path.display());
            }
        }
        // Goal 2 moved 5 m away, then into the centre of sphere_large: refused, naming the goal and why.
        let tmp = std::env::temp_dir().join(format!("urcem-check-goals-{}", std::process::id()));
        std::fs::create_dir_all(&tmp).unwrap();
        let urdf = repo("assets/ur5e.urdf").canonicalize().unwrap();
        let tool = repo("assets/robotiq_hande.toml").canonicalize().unwrap();
        let text = std::fs::read_to_string(dir.join("collision_avoidance.toml"))
            .unwrap()
            .replace(
                "\"../../assets/ur5e.urdf\"",
                &format!("{:?}", urdf.display().to_string()),
            )
            .replace(
                "\"robotiq_hande.toml\"",
                &format!("{:?}", tool.display().to_string()),
            );
        for (i, (to, why)) in [
            (
                "position = [5.0, -0.686, 0.239]",
                "no inverse kinematics solution",
            ),
            (
                "position = [-0.15, -0.486, 0.309]",
                "inside the safety distance of `sphere_large`",
            ),
        ]
        .into_iter()
        .enumerate()
        {
            let bad = tmp.join(format!("unreachable-{i}.toml"));
            std::fs::write(&bad, text.replace("position = [-0.3, -0.686, 0.239]", to)).unwrap();
            let r = check(&bad, Kind::Scene);
            let _ = std::fs::remove_file(&bad);
            let err = r.unwrap_err();
            assert!(
                err.contains("goal 2 at") && err.contains(why) && err.contains("tolerances"),
                "{err}"
            );
        }
    }

    #[test]
    fn an_out_of_range_value_names_file_and_key() {
        let dir = std::env::temp_dir().join(format!("urcem-check-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let text = std::fs::read_to_string(repo("config/planner-sim.toml")).unwrap();
        let bad = dir.join("planner-bad.toml");
        let scene = repo("config/scenes/collision_avoidance.toml");
        let text = text
            .replace("segment_points = 41", "segment_points = 100")
            .replace(
                "\"scenes/collision_avoidance.toml\"",
                &format!("{:?}", scene.display().to_string()),
            );
        std::fs::write(&bad, text).unwrap();
        let r = check_all(std::slice::from_ref(&bad), None);
        let err = r[0].2.as_ref().unwrap_err();
        assert!(
            err.contains("planner-bad.toml")
                && err.contains("segment_points")
                && err.contains("2..=64"),
            "{err}"
        );
        // Per-joint arrays are exactly 6 values, in the servo config and every other one.
        let servo = std::fs::read_to_string(repo("config/servo.toml")).unwrap();
        for (i, (from, to)) in [
            (
                "q_max = [6.2, 6.2, 3.1, 6.2, 6.2, 6.2]",
                "q_max = [6.2, 6.2, 3.1, 6.2, 6.2, 6.2, 6.2]".to_string(),
            ),
            (
                "v_max = [1.0, 1.0, 1.0, 1.2, 1.2, 1.2]",
                format!("v_max = [{}]", vec!["1.0"; 100_000].join(", ")),
            ),
        ]
        .into_iter()
        .enumerate()
        {
            let bad = dir.join(format!("servo-bad{i}.toml"));
            std::fs::write(&bad, servo.replace(from, &to)).unwrap();
            let r = check_all(std::slice::from_ref(&bad), None);
            let err = r[0].2.as_ref().unwrap_err();
            assert!(
                err.contains(&format!("servo-bad{i}.toml"))
                    && err.contains(&from[..5])
                    && err.contains("exactly 6"),
                "{}",
                &err[..err.len().min(400)]
            );
        }
        // An unknown key and a syntax error: file, line, key (and the allowed keys) on one line.
        let bad = dir.join("servo-unknown.toml");
        std::fs::write(&bad, servo.replace("[robot]\n", "[robot]\nhots = 1\n")).unwrap();
        let r = check_all(std::slice::from_ref(&bad), None);
        let err = r[0].2.as_ref().unwrap_err();
        assert!(
            err.contains("servo-unknown.toml: line ")
                && err.contains("key `robot.hots`")
                && err.contains("`host`")
                && !err.contains('\n'),
            "{err}"
        );
        let bad = dir.join("broken.toml");
        std::fs::write(&bad, "[robot\nhost = 1\n").unwrap();
        let r = check_all(std::slice::from_ref(&bad), None);
        let err = r[0].2.as_ref().unwrap_err();
        assert!(
            err.contains("broken.toml: line 1, column ") && err.contains("not valid TOML"),
            "{err}"
        );
        let unknown = dir.join("what.toml");
        std::fs::write(&unknown, "x = 1\n").unwrap();
        let r = check_all(std::slice::from_ref(&unknown), None);
        assert!(r[0].2.as_ref().unwrap_err().contains("cannot tell"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
