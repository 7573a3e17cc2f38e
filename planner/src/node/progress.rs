//! Goal progress that survives a planner restart.
//!
//! `urcem-planner` with a `state_dir` keeps one small file per scene, `progress-<scene name>-<hash>.toml`, where
//! `<hash>` is the FNV-1a hash of the scene file's bytes (so an edited scene starts afresh). It holds the goal
//! index, the goals reached and, when the goals came from a `TaskCommand`, that command's identity. The runner
//! rewrites it atomically (temporary file, fsync, rename, fsync of the folder) whenever the progress changes and
//! reads it once at start: a planner restarted by systemd (`Restart=on-failure`) or by `urcem demo
//! --restart-planner-at` continues where the scene's progress stands; reached goals stay reached. To start a scene
//! from its first goal, delete the file (`urcem demo` clears its own state folder at the start of every run).

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use shm_types::TaskCommand;
use sim_backend::world::Scene;

use super::task::Progress;

/// Version of the file's format.
pub const FORMAT: u32 = 1;

/// Which task command a goal sequence came from: its stamp and a hash of its content.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TaskId {
    /// `header.stamp_ns` of the command.
    pub stamp_ns: u64,
    /// FNV-1a of its kind, targets and flags.
    pub hash: u64,
}

impl TaskId {
    /// The identity of `t`.
    pub fn of(t: &TaskCommand) -> Self {
        let mut h = Fnv::new();
        h.write(&t.kind.to_le_bytes());
        h.write(&t.n_targets.to_le_bytes());
        for row in &t.targets[..(t.n_targets as usize).min(t.targets.len())] {
            for v in row {
                h.write(&v.to_bits().to_le_bytes());
            }
        }
        h.write(&t.flags.to_le_bytes());
        Self {
            stamp_ns: t.header.stamp_ns,
            hash: h.finish(),
        }
    }
}

/// What the file keeps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Saved {
    /// The task command the goals came from; none for the scene's own goals.
    pub task: Option<TaskId>,
    /// Where the sequence stands.
    pub progress: Progress,
    /// That task command itself: a restarted planner takes it up again (the program that sent it may be gone, and
    /// with its publisher iceoryx2's copy of it).
    pub command: Option<TaskCommand>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileContent {
    format: u32,
    scene: String,
    scene_hash: String,
    #[serde(default)]
    task: Option<TaskId>,
    progress: Progress,
    #[serde(default)]
    command: Option<SavedCommand>,
}

/// A [`TaskCommand`] in the file: every field but the header's sequence bookkeeping.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SavedCommand {
    stamp_ns: u64,
    id: u64,
    kind: u32,
    targets: Vec<[f64; 7]>,
    weights: [f64; 3],
    body_id: i32,
    body_name: String,
    flags: u32,
    pos_tolerance_m: f64,
    rot_tolerance_rad: f64,
    speed: f64,
    timeout_s: f64,
    offset: [f64; 7],
}

impl SavedCommand {
    fn of(t: &TaskCommand) -> Self {
        Self {
            stamp_ns: t.header.stamp_ns,
            id: t.id,
            kind: t.kind,
            targets: t.targets().to_vec(),
            weights: t.weights,
            body_id: t.body_id,
            body_name: t.body_name_str().to_string(),
            flags: t.flags,
            pos_tolerance_m: t.pos_tolerance_m,
            rot_tolerance_rad: t.rot_tolerance_rad,
            speed: t.speed,
            timeout_s: t.timeout_s,
            offset: t.offset,
        }
    }

    /// The command, or what is wrong with the saved one (the planner judges its values again when it takes it up).
    fn command(&self) -> Result<TaskCommand, String> {
        if self.targets.len() > shm_types::MAX_TARGETS {
            return Err(format!(
                "command: {} targets (at most {})",
                self.targets.len(),
                shm_types::MAX_TARGETS
            ));
        }
        if self.body_name.len() > shm_types::NAME_LEN {
            return Err(format!("command: body name `{}` too long", self.body_name));
        }
        let mut t = TaskCommand {
            kind: self.kind,
            n_targets: self.targets.len() as u32,
            weights: self.weights,
            body_id: self.body_id,
            flags: self.flags,
            id: self.id,
            pos_tolerance_m: self.pos_tolerance_m,
            rot_tolerance_rad: self.rot_tolerance_rad,
            speed: self.speed,
            timeout_s: self.timeout_s,
            offset: self.offset,
            body_name: shm_types::name_to_bytes(&self.body_name),
            ..Default::default()
        };
        t.header.stamp_ns = self.stamp_ns;
        t.targets[..self.targets.len()].copy_from_slice(&self.targets);
        Ok(t)
    }
}

/// A progress file that cannot be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ProgressError {
    /// Reading or writing failed.
    #[error("progress file {file}: {what}: {source}")]
    Io {
        /// The file (or folder).
        file: PathBuf,
        /// What was being done.
        what: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// The content does not parse, or belongs to another scene.
    #[error("progress file {file}: {what}")]
    Invalid {
        /// The file.
        file: PathBuf,
        /// What is wrong.
        what: String,
    },
}

/// The progress file of one scene in a state folder.
#[derive(Debug, Clone)]
pub struct ProgressFile {
    path: PathBuf,
    scene: String,
    scene_hash: String,
}

impl ProgressFile {
    /// The file for `scene` in `state_dir` (created if missing). The scene's file is read for its hash.
    pub fn new(state_dir: &Path, scene: &Scene) -> Result<Self, ProgressError> {
        std::fs::create_dir_all(state_dir).map_err(|source| ProgressError::Io {
            file: state_dir.to_path_buf(),
            what: "creating the state folder",
            source,
        })?;
        let text = shm_types::config_error::read_text(
            &scene.path,
            shm_types::config_error::MAX_CONFIG_BYTES,
        )
        .map_err(|source| ProgressError::Io {
            file: scene.path.clone(),
            what: "reading the scene for its hash",
            source,
        })?;
        let mut h = Fnv::new();
        h.write(text.as_bytes());
        let scene_hash = format!("{:016x}", h.finish());
        let safe: String = scene
            .name
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        Ok(Self {
            path: state_dir.join(format!("progress-{safe}-{scene_hash}.toml")),
            scene: scene.name.clone(),
            scene_hash,
        })
    }

    /// Where the file is.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The saved progress; `None` when there is no file yet.
    pub fn load(&self) -> Result<Option<Saved>, ProgressError> {
        let text = match shm_types::config_error::read_text(
            &self.path,
            shm_types::config_error::MAX_CONFIG_BYTES,
        ) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => {
                return Err(ProgressError::Io {
                    file: self.path.clone(),
                    what: "reading",
                    source,
                });
            }
        };
        let invalid = |what: String| ProgressError::Invalid {
            file: self.path.clone(),
            what,
        };
        let c: FileContent = toml::from_str(&text).map_err(|e| invalid(e.to_string()))?;
        if c.format != FORMAT {
            return Err(invalid(format!(
                "format {} (this build reads {FORMAT})",
                c.format
            )));
        }
        if c.scene != self.scene || c.scene_hash != self.scene_hash {
            return Err(invalid(format!(
                "written for scene `{}` ({}), not `{}` ({})",
                c.scene, c.scene_hash, self.scene, self.scene_hash
            )));
        }
        let command = c
            .command
            .as_ref()
            .map(SavedCommand::command)
            .transpose()
            .map_err(invalid)?;
        Ok(Some(Saved {
            task: c.task,
            progress: c.progress,
            command,
        }))
    }

    /// Writes `s` atomically: a reader (or a crash at any point) sees the old file or the new one, never a part.
    pub fn store(&self, s: &Saved) -> Result<(), ProgressError> {
        let c = FileContent {
            format: FORMAT,
            scene: self.scene.clone(),
            scene_hash: self.scene_hash.clone(),
            task: s.task,
            progress: s.progress,
            command: s.command.as_ref().map(SavedCommand::of),
        };
        let text = toml::to_string(&c).map_err(|e| ProgressError::Invalid {
            file: self.path.clone(),
            what: e.to_string(),
        })?;
        let tmp = self
            .path
            .with_extension(format!("toml.tmp{}", std::process::id()));
        let io = |what: &'static str| {
            let file = self.path.clone();
            move |source| ProgressError::Io { file, what, source }
        };
        {
            let mut f = std::fs::File::create(&tmp).map_err(io("creating the temporary file"))?;
            f.write_all(text.as_bytes())
                .map_err(io("writing the temporary file"))?;
            f.sync_all().map_err(io("syncing the temporary file"))?;
        }
        std::fs::rename(&tmp, &self.path).map_err(io("renaming the temporary file"))?;
        if let Some(dir) = self.path.parent()
            && let Ok(d) = std::fs::File::open(dir)
        {
            let _ = d.sync_all();
        }
        Ok(())
    }
}

/// FNV-1a, 64 bit: a stable hash (std's `DefaultHasher` may change between Rust releases).
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn write(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 ^= u64::from(*b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    fn finish(&self) -> u64 {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> Scene {
        Scene::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/scenes/collision_avoidance.toml"
        )))
        .unwrap()
    }

    fn temp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("urcem-progress-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn progress_round_trips_and_is_keyed_by_scene_name_and_hash() {
        let dir = temp("rt");
        let s = scene();
        let f = ProgressFile::new(&dir, &s).unwrap();
        assert_eq!(f.load().unwrap(), None, "no file yet");
        let saved = Saved {
            task: Some(TaskId {
                stamp_ns: 5,
                hash: 7,
            }),
            progress: Progress {
                index: 2,
                reached: 2,
                within: false,
            },
            command: None,
        };
        f.store(&saved).unwrap();
        assert_eq!(f.load().unwrap(), Some(saved));
        // With the task's command: every field comes back.
        let mut t = TaskCommand {
            kind: shm_types::TaskKind::FollowBody as u32,
            n_targets: 2,
            id: 0x1234,
            pos_tolerance_m: 0.002,
            rot_tolerance_rad: 0.05,
            speed: 1.0,
            timeout_s: 30.0,
            offset: [0.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0],
            body_name: shm_types::name_to_bytes("target"),
            weights: [1.0, 2.0, 3.0],
            flags: 1,
            body_id: -1,
            ..Default::default()
        };
        t.header.stamp_ns = 99;
        t.targets[0] = [0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0];
        t.targets[1] = [0.4, 0.5, 0.6, 0.0, 1.0, 0.0, 0.0];
        let with = Saved {
            command: Some(t),
            ..saved
        };
        f.store(&with).unwrap();
        assert_eq!(f.load().unwrap(), Some(with));
        let name = f.path().file_name().unwrap().to_string_lossy().to_string();
        assert!(
            name.starts_with("progress-collision_avoidance-") && name.ends_with(".toml"),
            "{name}"
        );
        // Only the file itself is left: the temporary one was renamed.
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        // Another scene file (edited: other bytes) has another file.
        let mut edited = s.clone();
        let copy = dir.join("collision_avoidance.toml");
        let text = std::fs::read_to_string(&s.path).unwrap() + "\n# edited\n";
        std::fs::write(&copy, text).unwrap();
        edited.path = copy;
        let g = ProgressFile::new(&dir, &edited).unwrap();
        assert_ne!(g.path(), f.path());
        assert_eq!(g.load().unwrap(), None);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_corrupt_or_foreign_file_is_an_error_naming_it() {
        let dir = temp("bad");
        let f = ProgressFile::new(&dir, &scene()).unwrap();
        std::fs::write(f.path(), "format = 1\nscene = ").unwrap();
        let e = f.load().unwrap_err().to_string();
        assert!(e.contains(&f.path().display().to_string()), "{e}");
        let foreign = "format = 1\nscene = \"push\"\nscene_hash = \"0\"\n[progress]\nindex = 1\nreached = 1\nwithin = false\n";
        std::fs::write(f.path(), foreign).unwrap();
        let e = f.load().unwrap_err().to_string();
        assert!(e.contains("push"), "{e}");
        // A progress file is a config-sized file: 2 MB of it is refused unread, naming the limit.
        std::fs::write(f.path(), "#".repeat(2 << 20)).unwrap();
        let e = f.load().unwrap_err().to_string();
        assert!(
            e.contains(&f.path().display().to_string())
                && e.contains("file is 2097152 bytes; config files are limited to 1 MiB"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn task_identity_follows_the_content_and_the_stamp() {
        let mut t = TaskCommand {
            n_targets: 1,
            ..Default::default()
        };
        t.targets[0] = [0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0];
        let a = TaskId::of(&t);
        assert_eq!(a, TaskId::of(&t));
        t.targets[0][0] = 0.11;
        assert_ne!(a.hash, TaskId::of(&t).hash);
        t.targets[0][0] = 0.1;
        t.header.stamp_ns = 9;
        assert_ne!(a, TaskId::of(&t));
    }
}
