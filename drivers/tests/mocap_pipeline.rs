//! The mocap pipeline: transform, calibration, config, roles, staleness and health counters.

use drivers::mocap::{self, Ingest, MocapConfig, RawBody, Transform};
use nalgebra::{UnitQuaternion, Vector3};
use shm_types::frames::{BodyRole, BodyShape, Frame, MocapFrame};

const CONFIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/mocap.toml");

fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
}

#[test]
fn y_up_to_z_up_maps_motive_axes_to_the_robot_axes() {
    let t = Transform::y_up_to_z_up();
    assert!(
        close(t.point([0.0, 1.0, 0.0]), [0.0, 0.0, 1.0], 1e-12),
        "Motive up is robot up"
    );
    assert!(close(t.point([1.0, 0.0, 0.0]), [1.0, 0.0, 0.0], 1e-12));
    assert!(
        close(t.point([0.0, 0.0, 1.0]), [0.0, -1.0, 0.0], 1e-12),
        "right-handed"
    );
    // An identity orientation in Motive is +90° about x in the robot frame (w, x, y, z).
    let q = t.orientation_xyzw([0.0, 0.0, 0.0, 1.0]).expect("unit");
    let h = std::f64::consts::FRAC_1_SQRT_2;
    assert!(
        q.iter()
            .zip([h, h, 0.0, 0.0])
            .all(|(a, b)| (a - b).abs() < 1e-12),
        "{q:?}"
    );
    assert_eq!(
        t.orientation_xyzw([0.0; 4]),
        None,
        "a zero quaternion is not a rotation"
    );
    assert_eq!(t.orientation_xyzw([f64::NAN, 0.0, 0.0, 1.0]), None);
}

use test_support::rng::Lcg;

#[test]
fn calibration_recovers_a_known_transform_from_noisy_points() {
    let truth = Transform {
        rotation: UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
        translation: Vector3::new(0.4, -1.2, 0.05),
    }
    .after(&Transform::y_up_to_z_up());
    let mut rng = Lcg(7);
    let noise = 0.001; // m, per coordinate
    let pairs: Vec<([f64; 3], [f64; 3])> = (0..12)
        .map(|_| {
            let m = [
                rng.symmetric() * 1.5,
                rng.symmetric() * 1.0 + 1.0,
                rng.symmetric() * 1.5,
            ];
            let r = truth.point(m);
            (
                m,
                [
                    r[0] + noise * rng.symmetric(),
                    r[1] + noise * rng.symmetric(),
                    r[2] + noise * rng.symmetric(),
                ],
            )
        })
        .collect();
    let c = mocap::calibrate(&pairs).expect("calibrate");
    let angle = (c.transform.rotation.inverse() * truth.rotation).angle();
    assert!(angle < 2e-3, "rotation off by {angle} rad");
    assert!((c.transform.translation - truth.translation).norm() < 3e-3);
    assert!(c.rms > 0.0 && c.rms < 2.0 * noise, "rms {}", c.rms);
    assert_eq!(c.residuals.len(), 12);
    // Exact points: exact fit.
    let exact: Vec<_> = pairs.iter().map(|(m, _)| (*m, truth.point(*m))).collect();
    let c = mocap::calibrate(&exact).expect("exact");
    assert!(c.rms < 1e-9, "rms {}", c.rms);
}

#[test]
fn calibration_refuses_degenerate_input() {
    let line: Vec<_> = (0..6)
        .map(|i| ([i as f64, 0.0, 0.0], [0.0, i as f64, 0.0]))
        .collect();
    let e = mocap::calibrate(&line).unwrap_err();
    assert!(matches!(e, mocap::CalibError::Degenerate { .. }), "{e}");
    assert!(e.to_string().contains("collinear"), "{e}");
    let few = &line[..3];
    assert_eq!(
        mocap::calibrate(few).unwrap_err(),
        mocap::CalibError::TooFewPoints(3)
    );
    let same = vec![([1.0, 2.0, 3.0], [0.0; 3]); 5];
    assert!(matches!(
        mocap::calibrate(&same),
        Err(mocap::CalibError::Degenerate { .. })
    ));
    // A plane is enough.
    let plane: Vec<_> = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]
        .iter()
        .map(|p| ([p[0], p[1], 0.0], [p[0] + 1.0, p[1], 0.0]))
        .collect();
    assert!(mocap::calibrate(&plane).expect("plane").rms < 1e-9);
}

#[test]
fn points_csv_is_read_with_header_and_comments_and_errors_name_the_line() {
    let text = "mocap_x,mocap_y,mocap_z,robot_x,robot_y,robot_z\n# measured 2026-12-13\n0,0,0, 1,2,3\n\n1,0,0,2,2,3 # tip\n";
    let p = mocap::read_points_csv("pts.csv", text).expect("csv");
    assert_eq!(
        p,
        vec![
            ([0.0; 3], [1.0, 2.0, 3.0]),
            ([1.0, 0.0, 0.0], [2.0, 2.0, 3.0])
        ]
    );
    let e = mocap::read_points_csv("pts.csv", "0,0,0,1,2,3\n1,2,x,1,2,3\n").unwrap_err();
    assert!(e.to_string().starts_with("pts.csv:2:"), "{e}");
    let e = mocap::read_points_csv("pts.csv", "0,0,0,1,2\n").unwrap_err();
    assert!(e.to_string().contains("expected 6 numbers"), "{e}");
}

#[test]
fn the_shipped_config_is_valid() {
    let c = MocapConfig::load(std::path::Path::new(CONFIG)).expect("config/mocap.toml");
    assert_eq!(c.domain, "urcem");
    assert!(matches!(c.source, mocap::SourceConfig::NatNet(_)));
    assert!(c.transform.y_up_to_z_up);
    assert_eq!(c.bodies.len(), 3);
    assert_eq!(c.bodies[0].role, BodyRole::Obstacle);
    assert_eq!(c.bodies[0].shape, BodyShape::Sphere);
    assert_eq!(c.bodies[0].size, [0.05, 0.0, 0.0]);
    assert_eq!(c.bodies[2].shape, BodyShape::None);
}

#[test]
fn config_errors_name_the_key_and_the_allowed_values() {
    let base = "[natnet]\nserver = \"10.0.0.1\"\n";
    for (extra, key, words) in [
        (
            "[[body]]\nname = \"b\"\nrole = \"wall\"\n",
            "body[0].role",
            "obstacle",
        ),
        (
            "[[body]]\nname = \"b\"\nrole = \"obstacle\"\nshape = \"box\"\nsize = [0.1]\n",
            "body[0].size",
            "needs 3",
        ),
        (
            "[transform]\nrotation = [1.0, 1.0, 0.0, 0.0]\n",
            "transform.rotation",
            "unit quaternion",
        ),
        (
            "[health]\nstale_after_ms = 0\n",
            "health.stale_after_ms",
            "1 to 10000",
        ),
        ("colour = 3\n", "colour", "unknown field"),
    ] {
        let text = if extra.starts_with('[') {
            format!("{base}{extra}")
        } else {
            format!("{extra}{base}")
        };
        let e = MocapConfig::parse("m.toml", &text).unwrap_err();
        assert_eq!(e.key.as_deref(), Some(key), "{e}");
        assert_eq!(
            e.file.as_deref(),
            Some(std::path::Path::new("m.toml")),
            "{e}"
        );
        assert!(e.allowed.is_some(), "{e:?}");
        assert!(e.to_string().starts_with("m.toml: "), "{e}");
        assert!(e.to_string().contains(words), "{e}");
    }
    let e = MocapConfig::parse("m.toml", "source = \"vrpn\"\n[vrpn]\ntarget = \"nohost\"\n")
        .unwrap_err();
    assert_eq!(e.key.as_deref(), Some("vrpn.target"));
    let c = MocapConfig::parse(
        "m.toml",
        "[vrpn]\ntarget = \"Tracker0@tcp://127.0.0.1:3883\"\n",
    )
    .expect("vrpn");
    assert!(matches!(c.source, mocap::SourceConfig::Vrpn(_)));
}

#[test]
fn config_errors_carry_file_key_found_and_allowed_as_fields() {
    use drivers::mocap::ConfigErrorKind;
    let base = "[natnet]\nserver = \"10.0.0.1\"\n";
    // Out of range.
    let e = MocapConfig::parse(
        "m.toml",
        &format!("{base}[health]\nstatus_period_ms = 20000\n"),
    )
    .unwrap_err();
    assert_eq!(e.kind, ConfigErrorKind::Value);
    assert_eq!(e.file.as_deref(), Some(std::path::Path::new("m.toml")));
    assert_eq!(e.key.as_deref(), Some("health.status_period_ms"));
    assert_eq!(e.found.as_deref(), Some("20000"));
    assert_eq!(e.allowed.as_deref(), Some("1 to 10000 ms"));
    // An unknown key, in an array of tables.
    let e = MocapConfig::parse(
        "m.toml",
        &format!("{base}[[body]]\nname = \"a\"\nrole = \"goal\"\n[[body]]\nname = \"b\"\nrol = \"goal\"\n"),
    )
    .unwrap_err();
    assert_eq!(e.kind, ConfigErrorKind::UnknownKey);
    assert_eq!(e.key.as_deref(), Some("body[1].rol"));
    assert!(e.allowed.as_deref().unwrap().contains("`role`"), "{e:?}");
    assert_eq!(e.line, Some(8));
    // A missing file.
    let e = MocapConfig::load(std::path::Path::new("/nonexistent/mocap.toml")).unwrap_err();
    assert_eq!(e.kind, ConfigErrorKind::Read);
    assert!(
        e.to_string()
            .starts_with("/nonexistent/mocap.toml: cannot read"),
        "{e}"
    );
}

fn raw(id: i32, name: &str, x: f64, tracked: bool) -> RawBody<'_> {
    RawBody {
        id,
        name,
        pos: [x, 0.0, 0.0],
        quat_xyzw: [0.0, 0.0, 0.0, 1.0],
        tracked,
        mean_error: 0.0001,
    }
}

fn cfg() -> MocapConfig {
    MocapConfig::parse(
        "t.toml",
        "[natnet]\nserver = \"127.0.0.1\"\n[health]\nstale_after_ms = 100\n[[body]]\nname = \"ball\"\nrole = \"obstacle\"\nsize = [0.05]\n[[body]]\nname = \"goal\"\nrole = \"goal\"\n",
    )
    .expect("cfg")
}

const MS: u64 = 1_000_000;

#[test]
fn stale_bodies_turn_invalid_and_recover_when_seen_again() {
    let mut ing = Ingest::new(&cfg());
    ing.begin(Some(1));
    ing.body(&raw(3, "ball", 0.5, true), 1000 * MS);
    ing.body(&raw(9, "unlisted", 0.1, true), 1000 * MS);
    let f = *ing.finish(1, 1000 * MS, 42, 1000 * MS);
    f.validate().expect("valid frame");
    let b = f.bodies();
    assert_eq!(b.len(), 3, "configured bodies first, then others seen");
    assert_eq!(
        (b[0].name_str(), b[0].id, b[0].is_valid()),
        ("ball", 3, true)
    );
    assert_eq!(b[0].role, BodyRole::Obstacle as u32);
    assert_eq!(b[0].size[0], 0.05);
    assert_eq!(
        (b[1].name_str(), b[1].is_valid(), b[1].age_ns),
        ("goal", false, u64::MAX),
        "never seen: invalid"
    );
    assert_eq!(
        (b[2].name_str(), b[2].role),
        ("unlisted", BodyRole::None as u32)
    );
    assert_eq!(f.header.source_stamp_ns, 42);
    assert_eq!(ing.stats().invalid_bodies, 1);

    // 50 ms later, no new data: still valid, aged.
    let f = *ing.refresh(1050 * MS);
    assert!(f.bodies()[0].is_valid());
    assert_eq!(f.bodies()[0].age_ns, 50 * MS);
    // 150 ms: stale.
    let f = *ing.refresh(1150 * MS);
    assert!(!f.bodies()[0].is_valid());
    assert_eq!(f.bodies()[0].age_ns, 150 * MS);
    assert_eq!(f.bodies()[0].pos, [0.5, 0.0, 0.0], "last known pose kept");
    f.validate().expect("valid frame");
    // Seen again: valid again.
    ing.begin(Some(2));
    ing.body(&raw(3, "ball", 0.6, true), 1200 * MS);
    let f = *ing.finish(2, 1200 * MS, 43, 1200 * MS);
    assert!(f.bodies()[0].is_valid());
    assert_eq!(f.bodies()[0].pos, [0.6, 0.0, 0.0]);
}

#[test]
fn untracked_bodies_are_invalid_at_once_and_keep_the_last_good_pose() {
    let mut ing = Ingest::new(&cfg());
    ing.body(&raw(3, "ball", 0.5, true), 0);
    ing.finish(1, 0, 0, 0);
    ing.body(&raw(3, "ball", 9.0, false), MS);
    let f = *ing.finish(2, MS, 0, MS);
    assert!(!f.bodies()[0].is_valid());
    assert_eq!(f.bodies()[0].pos, [0.5, 0.0, 0.0]);
    assert_eq!(f.bodies()[0].age_ns, MS);
    // A non-finite pose is dropped and counted.
    ing.body(
        &RawBody {
            pos: [f64::NAN, 0.0, 0.0],
            ..raw(3, "ball", 0.0, true)
        },
        2 * MS,
    );
    assert_eq!(ing.stats().bad_poses, 1);
    ing.finish(3, 2 * MS, 0, 2 * MS)
        .validate()
        .expect("valid frame");
}

#[test]
fn gaps_and_overflow_are_counted() {
    let mut ing = Ingest::new(&cfg());
    for n in [1, 2, 5, 6, 3] {
        ing.begin(Some(n));
    }
    assert_eq!(
        ing.stats().gaps,
        2,
        "3 and 4 missing; going back (a restart) is no gap"
    );
    for i in 0..40 {
        ing.body(&raw(100 + i, &format!("b{i}"), 0.0, true), 0);
    }
    let f: MocapFrame = *ing.finish(7, 0, 0, 0);
    assert_eq!(f.n_bodies, 32);
    assert_eq!(ing.stats().overflow, 10, "2 configured + 30 seen fit");
}

#[test]
fn bodies_are_matched_by_configured_id_when_names_are_unknown() {
    let c = MocapConfig::parse(
        "t.toml",
        "[natnet]\nserver = \"127.0.0.1\"\n[[body]]\nname = \"ball\"\nid = 7\nrole = \"obstacle\"\nsize = [0.05]\n",
    )
    .expect("cfg");
    let mut ing = Ingest::new(&c);
    ing.body(&raw(7, "", 0.3, true), 0);
    let f = *ing.finish(1, 0, 0, 0);
    assert_eq!(f.n_bodies, 1);
    assert_eq!(
        (f.bodies()[0].name_str(), f.bodies()[0].pos[0]),
        ("ball", 0.3)
    );
}

#[test]
fn the_configured_transform_is_applied() {
    let c = MocapConfig::parse(
        "t.toml",
        "[natnet]\nserver = \"127.0.0.1\"\n[transform]\ny_up_to_z_up = true\ntranslation = [1.0, 0.0, 0.0]\n",
    )
    .expect("cfg");
    let mut ing = Ingest::new(&c);
    ing.body(
        &RawBody {
            pos: [0.0, 2.0, 0.0],
            ..raw(1, "b", 0.0, true)
        },
        0,
    );
    let f = *ing.finish(1, 0, 0, 0);
    assert!(
        close(f.bodies()[0].pos, [1.0, 0.0, 2.0], 1e-12),
        "{:?}",
        f.bodies()[0].pos
    );
}

#[test]
fn a_body_seen_before_its_name_keeps_one_track() {
    let mut ing = Ingest::new(&cfg());
    ing.body(&raw(5, "", 0.1, true), 0);
    ing.finish(1, 0, 0, 0);
    ing.body(&raw(5, "late_name", 0.2, true), MS);
    let f = *ing.finish(2, MS, 0, MS);
    assert_eq!(f.n_bodies, 3, "2 configured + 1");
    assert_eq!(
        (f.bodies()[2].name_str(), f.bodies()[2].pos[0]),
        ("late_name", 0.2)
    );
}

#[test]
fn a_configured_body_seen_before_its_name_is_not_duplicated() {
    let mut ing = Ingest::new(&cfg());
    ing.body(&raw(5, "", 0.1, true), 0);
    assert_eq!(ing.finish(1, 0, 0, 0).n_bodies, 3);
    ing.body(&raw(5, "ball", 0.2, true), MS);
    let f = *ing.finish(2, MS, 0, MS);
    assert_eq!(
        f.n_bodies, 2,
        "the nameless track is merged into the configured one"
    );
    assert_eq!(
        (f.bodies()[0].name_str(), f.bodies()[0].pos[0]),
        ("ball", 0.2)
    );
}
