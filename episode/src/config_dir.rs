//! Where the `config/` folder is (the one with `scenes/` and `servo-sim.toml`, which an episode and `urcem demo`
//! run the servo with): one search for the CLI and the Python module.
//!
//! In order: `$URCEM_CONFIG_DIR` (when set and not empty); the scene file's folder and the folders above it (a
//! scene given by path brings its config with it: `…/config/scenes/x.toml` finds `…/config`, wherever the clone or
//! the copy is, and whatever the working directory); each of `starts` and the folders above it (the caller's: the
//! working directory, the executable); the `config/` of the clone this crate was built from, if it is still there
//! (an installed binary run outside any clone, with a scene file outside it too).

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use crate::EpisodeError;

/// The config folder for `scene` (a scene file, when the caller has one) searched from `starts` (see the module
/// docs), or [`EpisodeError::Config`] naming where it looked.
pub fn find(scene: Option<&Path>, starts: &[PathBuf]) -> Result<PathBuf, EpisodeError> {
    search(
        std::env::var_os("URCEM_CONFIG_DIR"),
        scene,
        starts,
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../config"),
    )
}

/// [`find`] with its inputs explicit: the variable's value, the scene, the starts, the built-in folder.
pub fn search(
    env: Option<OsString>,
    scene: Option<&Path>,
    starts: &[PathBuf],
    built_in: &Path,
) -> Result<PathBuf, EpisodeError> {
    if let Some(d) = env.filter(|d| !d.is_empty()) {
        return Ok(PathBuf::from(d));
    }
    let mut looked = Vec::new();
    // A relative scene path is relative to the working directory; `..` in it is resolved by the file system.
    let scene_dir = scene
        .map(|s| std::fs::canonicalize(s).unwrap_or_else(|_| s.to_path_buf()))
        .and_then(|s| s.parent().map(Path::to_path_buf));
    for start in scene_dir.iter().chain(starts) {
        looked.push(start.display().to_string());
        for dir in start.ancestors() {
            let c = dir.join("config");
            if c.join("scenes").is_dir() {
                return Ok(c);
            }
        }
    }
    if built_in.join("scenes").is_dir() {
        return Ok(built_in.to_path_buf());
    }
    looked.push(built_in.display().to_string());
    Err(EpisodeError::Config(format!(
        "cannot find the config/ folder with scenes/ (looked in and above {}): give a scene file inside a clone \
         (…/config/scenes/), run from the repository, or set URCEM_CONFIG_DIR",
        looked.join(", ")
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("urcem-config-dir-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d.canonicalize().unwrap()
    }

    fn clone_config() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../config")
            .canonicalize()
            .unwrap()
    }

    #[test]
    fn a_scene_file_brings_its_config_folder_whatever_the_working_directory() {
        let root = temp("scene");
        let scenes = root.join("elsewhere/config/scenes");
        std::fs::create_dir_all(&scenes).unwrap();
        let scene = scenes.join("mine.toml");
        std::fs::write(&scene, "").unwrap();
        // The working directory is the clone: the scene's own config still wins.
        let repo = clone_config().parent().unwrap().to_path_buf();
        let got = search(
            None,
            Some(&scene),
            std::slice::from_ref(&repo),
            &clone_config(),
        )
        .unwrap();
        assert_eq!(got, root.join("elsewhere/config"));
        // A link to it from outside finds the folder of the file it links to.
        let link = root.join("link.toml");
        std::os::unix::fs::symlink(&scene, &link).unwrap();
        let got = search(None, Some(&link), &[], Path::new("/nonexistent")).unwrap();
        assert_eq!(got, root.join("elsewhere/config"));
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn a_scene_outside_any_clone_run_outside_it_uses_the_built_in_clone() {
        let root = temp("outside");
        let scene = root.join("mine.toml");
        std::fs::write(&scene, "").unwrap();
        let got = search(
            None,
            Some(&scene),
            std::slice::from_ref(&root),
            &clone_config(),
        )
        .unwrap();
        assert_eq!(got, clone_config());
        // Nothing anywhere: the error says where it looked.
        let e = search(
            None,
            Some(&scene),
            std::slice::from_ref(&root),
            Path::new("/nonexistent"),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("cannot find the config/ folder")
                && e.contains(&root.display().to_string())
                && e.contains("/nonexistent")
                && e.contains("URCEM_CONFIG_DIR"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn the_variable_wins_and_an_empty_one_is_unset() {
        let got = search(
            Some("/x/config".into()),
            None,
            &[],
            Path::new("/nonexistent"),
        )
        .unwrap();
        assert_eq!(got, PathBuf::from("/x/config"));
        let repo = clone_config().parent().unwrap().to_path_buf();
        let got = search(Some("".into()), None, &[repo], Path::new("/nonexistent")).unwrap();
        assert_eq!(got, clone_config());
    }
}
