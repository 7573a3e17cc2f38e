//! A self pair a shipped scene leaves out (`[robot] self_collision_exclude`) must be one the real geometry cannot
//! bring within `self_safety_distance`: for every excluded link pair, on UR's official meshes, over every pose the
//! joints between the two links can take.

use std::path::{Path, PathBuf};

use sim_backend::world::Scene;
use sim_backend::world::truth::TruthModel;

/// Grid step over each joint between the two links, rad (1°).
const STEP: f64 = std::f64::consts::PI / 180.0;

/// Bound on how far any point of the two links is from the axis of a joint between them, m. For the one pair the
/// scenes exclude (wrist_1 vs wrist_3; the joints wrist_2 and wrist_3 between), the UR5e's wrist offsets are
/// 0.0997 m and 0.0996 m and the links' hulls are within 0.05 m of their axes: 0.2 m bounds them.
const LEVER_M: f64 = 0.2;

fn scenes() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenes");
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    v.sort();
    v
}

/// The smallest mesh distance between the parts `a` and the parts `b` over a [`STEP`] grid of joints `between` on [−π, π), the other
/// joints at `q0`.
fn grid_min(truth: &TruthModel, a: &[usize], b: &[usize], between: &[usize], q0: &[f64]) -> f64 {
    let n = (2.0 * std::f64::consts::PI / STEP).round() as usize;
    let mut q = q0.to_vec();
    let mut min = f64::INFINITY;
    let mut idx = vec![0usize; between.len()];
    loop {
        for (k, &j) in between.iter().enumerate() {
            q[j] = -std::f64::consts::PI + idx[k] as f64 * STEP;
        }
        let placed = truth.place(&q);
        for &i in a {
            for &j in b {
                min = min.min(truth.part_distance(&placed, i, j));
            }
        }
        // next grid point (odometer order)
        let mut k = 0;
        while k < idx.len() {
            idx[k] += 1;
            if idx[k] < n {
                break;
            }
            idx[k] = 0;
            k += 1;
        }
        if k == idx.len() {
            return min;
        }
    }
}

#[test]
fn excluded_self_pairs_keep_the_self_safety_distance_on_the_meshes() {
    let mut checked = 0;
    // The same robot, tool and pair in several scenes: grid once (the safety distance is each scene's).
    let mut known: Vec<(String, f64)> = Vec::new();
    for path in scenes() {
        let scene = Scene::load(&path).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let doc: toml::Table = text.parse().unwrap();
        let Some(pairs) = doc["robot"].get("self_collision_exclude") else {
            continue;
        };
        let truth = TruthModel::new(&scene).unwrap();
        let safety = scene.collision.self_safety_distance;
        for pair in pairs.as_array().unwrap() {
            let names: Vec<&str> = pair
                .as_array()
                .unwrap()
                .iter()
                .map(|n| n.as_str().unwrap())
                .collect();
            // every part of each link (a link's mesh; the flange link's tool shapes)
            let parts = |link: &str| {
                let v: Vec<usize> = (0..truth.parts().len())
                    .filter(|&i| truth.parts()[i].link == link)
                    .collect();
                assert!(!v.is_empty(), "{}: no mesh for {link}", path.display());
                v
            };
            let (a, b) = (parts(names[0]), parts(names[1]));
            let (ba, bb) = (truth.parts()[a[0]].body, truth.parts()[b[0]].body);
            assert!(
                a.iter().all(|&i| truth.parts()[i].body == ba)
                    && b.iter().all(|&i| truth.parts()[i].body == bb)
            );
            let (lo, hi) = (ba.min(bb), ba.max(bb));
            // Body k + 1 follows joint k: the links' relative pose depends on joints lo..hi only, and is 2π-periodic
            // in each (revolute), so a grid over [−π, π) per joint covers every pose any joint range allows.
            let between: Vec<usize> = (lo..hi).collect();
            assert!(
                between.len() <= 2,
                "{}: {names:?} has {} joints between: grid it differently",
                path.display(),
                between.len()
            );
            let key = format!(
                "{} {} {names:?}",
                truth.robot().source().display(),
                truth.robot().tool().name
            );
            let min = match known.iter().find(|k| k.0 == key) {
                Some(k) => k.1,
                None => {
                    let m = grid_min(&truth, &a, &b, &between, &scene.start_q);
                    known.push((key, m));
                    m
                }
            };
            // Between grid points a joint is at most STEP/2 away, moving any point by at most STEP/2 · LEVER_M.
            let slack = between.len() as f64 * STEP / 2.0 * LEVER_M;
            eprintln!(
                "{}: {names:?} min mesh distance {min:.4} m over {} joints, grid slack {slack:.4} m, self safety {safety} m",
                scene.name,
                between.len()
            );
            assert!(
                min - slack >= safety,
                "{}: {names:?} comes within {min} m on the meshes (grid slack {slack} m): cannot be excluded \
                 below self_safety_distance {safety} m",
                scene.name
            );
            checked += 1;
        }
    }
    assert!(checked > 0, "no scene excludes a self pair: nothing proven");
}
