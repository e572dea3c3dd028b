//! The robots' surfaces: collision geometry read from the URDF, the pairs
//! that are checked, distances against Pinocchio + coal (reference data
//! from `scripts/coal_reference.py`), the distance gradient against finite
//! differences, and bad geometry refused with its link named.

use nalgebra::DVector;
use rand::Rng;
use rfsr_common::collision::{CollisionSet, Exclusion, PairGroup, HOME_CONTACT};
use rfsr_common::config::RunConfig;
use rfsr_common::dynamics::{forward_kinematics, integrate, Data};
use rfsr_common::env::{collision_set, Roles};
use rfsr_common::model::{ModelError, Shape};
use rfsr_common::spatial::Se3;
use rfsr_common::Model;
use rfsr_tests::{panda, panda_config, rng, robot};
use std::path::Path;

fn config_path(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../configs")
        .join(name)
}

/// Each shipped robot with its config and collision set.
fn robots() -> Vec<(Model, RunConfig, CollisionSet)> {
    let paper = RunConfig::from_file(config_path("paper.toml")).expect("paper.toml loads");
    [(robot(), paper), (panda(), panda_config())]
        .into_iter()
        .map(|(model, config)| {
            let roles = Roles::resolve(&config.task, &model, &config.physics.urdf).unwrap();
            let set = collision_set(&model, &roles, &config.reset.home_joints, &[]);
            (model, config, set)
        })
        .collect()
}

#[test]
fn every_link_with_mass_has_a_surface_and_the_tool_too() {
    for (model, config, _) in robots() {
        for f in &model.frames {
            let has = model.colliders.iter().any(|c| c.link == f.name);
            if f.inertia.mass > 0.0 {
                assert!(
                    has,
                    "{}: link {} has no collision geometry",
                    model.name, f.name
                );
            }
            if f.name == config.task.tool_frame {
                let on_tool = model.colliders.iter().any(|c| c.body == f.body);
                assert!(on_tool, "{}: nothing on the tool's body", model.name);
            }
        }
    }
}

#[test]
fn pairs_cover_each_group_and_leave_out_only_what_an_srdf_would() {
    for (model, _, set) in robots() {
        let mut count = [0usize; 3];
        for p in set.pairs() {
            count[p.group as usize] += 1;
        }
        println!(
            "{}: {} colliders, {} pairs (arm-base {}, arm-self {}), {} left out",
            model.name,
            set.len(),
            set.pairs().len(),
            count[0],
            count[1],
            set.excluded().len()
        );
        for &(a, b, why) in set.excluded() {
            println!("  left out {} - {}: {why:?}", set.name(a), set.name(b));
        }
        assert!(count[PairGroup::ArmBase as usize] > 0 && count[PairGroup::ArmSelf as usize] > 0);
        assert_eq!(
            count[PairGroup::Client as usize],
            0,
            "no client, no client pairs"
        );
        // The arm's links beyond the first two are all checked against the bus.
        let bus = (0..set.len())
            .find(|&i| set.name(i) == "satellite_0")
            .unwrap();
        let against_bus = set.pairs().iter().filter(|p| p.b == bus).count();
        assert!(
            against_bus >= 4,
            "{}: {against_bus} arm colliders checked against the bus",
            model.name
        );
    }
}

#[test]
fn no_checked_pair_touches_in_the_home_pose() {
    for (model, config, set) in robots() {
        let roles = Roles::resolve(&config.task, &model, &config.physics.urdf).unwrap();
        let mut q = model.neutral();
        for (&j, &a) in roles.arm().iter().zip(&config.reset.home_joints) {
            q[model.bodies[j + 1].idx_q] = a;
        }
        let mut data = Data::new(&model);
        forward_kinematics(&model, &mut data, q.as_slice());
        let mut out = set.scratch();
        set.distances(&data.o_m_i, &Se3::identity(), 10.0, &mut out);
        for (p, d) in set.pairs().iter().zip(&out.pairs) {
            assert!(
                d.exact && d.distance > HOME_CONTACT,
                "{}: {} - {} at {} m in the home pose",
                model.name,
                set.name(p.a),
                set.name(p.b),
                d.distance
            );
        }
        assert!(set
            .excluded()
            .iter()
            .all(|e| e.2 != Exclusion::SameBody || { set.attach(e.0) == set.attach(e.1) }));
    }
}

/// The distance's rate `row · v` matches the central difference of the
/// distance along `q ⊕ (±h v)` on random configurations, for every
/// separated pair: to 1e-8 (relative to 1 + |rate|) with a step of 1e-5
/// where no cylinder is in the pair; where one is, with a step of 1e-3 (GJK
/// stops within about 1e-5 m on curved cores, noise a smaller step would
/// amplify), 99 % of pairs to 1e-3 and all to 5e-3.
#[test]
fn distance_gradient_matches_finite_differences() {
    let mut rng = rng(40);
    let steps = [1e-5, 1e-3];
    let mut checked = 0;
    // Worst error where a cylinder is in the pair, and where none is.
    let mut worst = [0.0f64; 2];
    let mut curved_errors = Vec::new();
    for (model, _, set) in robots() {
        let mut data = Data::new(&model);
        let mut out = set.scratch();
        let mut row = vec![0.0; model.nv];
        let distances_at = |q: &DVector<f64>, data: &mut Data, out: &mut _| {
            forward_kinematics(&model, data, q.as_slice());
            set.distances(&data.o_m_i, &Se3::identity(), 10.0, out);
        };
        for _ in 0..40 {
            let mut q = model.neutral();
            for b in model.bodies.iter().skip(1) {
                q[b.idx_q] = rng.random_range(-3.0..3.0);
            }
            let v = DVector::from_fn(model.nv, |_, _| rng.random_range(-1.0..1.0));
            // Central differences with each step.
            let fd = steps.map(|h| {
                let mut ends = [set.scratch(), set.scratch()];
                for (sign, end) in [1.0, -1.0].into_iter().zip(ends.iter_mut()) {
                    let mut moved = q.clone();
                    integrate(
                        &model,
                        q.as_slice(),
                        v.as_slice(),
                        sign * h,
                        moved.as_mut_slice(),
                    );
                    distances_at(&moved, &mut data, end);
                }
                let [plus, minus] = ends;
                plus.pairs
                    .iter()
                    .zip(&minus.pairs)
                    .map(|(p, m)| (p.distance - m.distance) / (2.0 * h))
                    .collect::<Vec<_>>()
            });
            distances_at(&q, &mut data, &mut out);
            for (k, (pair, d)) in set.pairs().iter().zip(&out.pairs).enumerate() {
                if !d.exact || d.distance < 1e-3 {
                    continue;
                }
                set.distance_gradient(&model, &data, k, d, &mut row);
                let rate: f64 = row.iter().zip(v.iter()).map(|(a, b)| a * b).sum();
                let curved = [pair.a, pair.b]
                    .iter()
                    .any(|&i| matches!(set.shape(i), Shape::Cylinder { .. }));
                let fd = fd[curved as usize][k];
                let err = (rate - fd).abs() / (1.0 + fd.abs());
                worst[curved as usize] = worst[curved as usize].max(err);
                if curved {
                    curved_errors.push(err);
                }
                assert!(
                    err < if curved { 5e-3 } else { 1e-8 },
                    "{} {} - {}: rate {rate} vs finite difference {fd}",
                    model.name,
                    set.name(pair.a),
                    set.name(pair.b)
                );
                checked += 1;
            }
        }
    }
    println!(
        "{checked} pairs, worst error relative to 1 + |rate|: {:.2e} without a cylinder, {:.2e} with one",
        worst[0], worst[1]
    );
    curved_errors.sort_by(f64::total_cmp);
    let p99 = curved_errors[curved_errors.len() * 99 / 100];
    println!(
        "with a cylinder: median {:.1e}, 99th percentile {p99:.1e}",
        curved_errors[curved_errors.len() / 2]
    );
    assert!(p99 < 1e-3, "99th percentile {p99}");
    assert!(checked > 500, "only {checked} pairs checked");
}

#[test]
fn a_robot_without_collision_geometry_loads_with_no_colliders() {
    let text = std::fs::read_to_string(rfsr_common::model::default_urdf_path()).unwrap();
    let bare = strip_collisions(&text);
    let model = Model::from_urdf_str(&bare).expect("loads without <collision>");
    assert!(model.colliders.is_empty());
    assert_eq!(model.nv, robot().nv);
}

fn strip_collisions(text: &str) -> String {
    let mut out = String::new();
    let mut rest = text;
    while let Some(start) = rest.find("<collision>") {
        out.push_str(&rest[..start]);
        let end = rest[start..].find("</collision>").unwrap() + start + "</collision>".len();
        rest = &rest[end..];
    }
    out.push_str(rest);
    out
}

#[test]
fn bad_collision_geometry_is_refused_naming_its_link() {
    let text = std::fs::read_to_string(rfsr_common::model::default_urdf_path()).unwrap();
    let cases = [
        (
            r#"<cylinder radius="0.055" length="0.425"/>"#,
            r#"<cylinder radius="-0.055" length="0.425"/>"#,
            "cylinder radius is -0.055",
        ),
        (
            r#"<box size="0.6 0.6 0.5"/></geometry>
    </collision>"#,
            r#"<box size="0.6 0 0.5"/></geometry>
    </collision>"#,
            "box size y is 0",
        ),
        (
            r#"<cylinder radius="0.055" length="0.425"/>"#,
            r#"<mesh filename="upper_arm.stl"/>"#,
            "mesh 'upper_arm.stl', and URDF text read without its file",
        ),
    ];
    for (from, to, says) in cases {
        assert!(text.contains(from), "{from}");
        let bad = text.replacen(from, to, 1);
        let err = Model::from_urdf_str(&bad).expect_err(to);
        let message = err.to_string();
        assert!(
            matches!(err, ModelError::BadGeometry { .. }) && message.contains(says),
            "{message}"
        );
        assert!(
            message.contains("link '") && message.contains("(line "),
            "{message}"
        );
    }
}

/// Every checked pair's signed distance against Pinocchio + coal on the
/// same URDF, 30 random configurations per robot: a separated pair's to
/// 1e-9 m without a cylinder and 2e-5 m with one (GJK converges slowly on
/// curved cores: parry's and coal's stop at different points); a
/// penetrating pair's depth against the support-function minimum the script
/// searches for (an upper bound; coal's EPA is off on some deep cylinder
/// pairs): within 1e-6 m up to 2 cm deep, 1e-3 m deeper, never above it.
#[test]
fn distances_match_pinocchio_and_coal() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/collision_coal.json");
    let reference: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let sets = robots();
    // Separated without a cylinder, separated with one, penetrating by less
    // than 2 cm, by more.
    let mut worst = [0.0f64; 4];
    let mut counted = [0usize; 4];
    let mut coal_off = 0;
    for (robot, (model, _, set)) in reference["robots"].as_array().unwrap().iter().zip(&sets) {
        let mut data = Data::new(model);
        let mut out = set.scratch();
        for case in robot["cases"].as_array().unwrap() {
            let mut q = model.neutral();
            for (k, x) in case["q_base"].as_array().unwrap().iter().enumerate() {
                q[k] = x.as_f64().unwrap();
            }
            for (name, angle) in case["q"].as_object().unwrap() {
                let body = model.joint_id(name).unwrap();
                q[model.bodies[body].idx_q] = angle.as_f64().unwrap();
            }
            forward_kinematics(model, &mut data, q.as_slice());
            set.distances(&data.o_m_i, &Se3::identity(), f64::INFINITY, &mut out);
            for (p, d) in set.pairs().iter().zip(&out.pairs) {
                let (a, b) = (set.name(p.a), set.name(p.b));
                let lookup = |table: &str| {
                    [format!("{a}|{b}"), format!("{b}|{a}")]
                        .iter()
                        .find_map(|k| case[table].get(k))
                        .and_then(|v| v.as_f64())
                };
                let curved = [p.a, p.b]
                    .iter()
                    .any(|&i| matches!(set.shape(i), Shape::Cylinder { .. }));
                let (class, err) = match lookup("depths") {
                    Some(depth) => {
                        assert!(
                            -d.distance <= depth + 1e-6,
                            "{a} - {b}: depth {} above {depth}",
                            -d.distance
                        );
                        let coal = lookup("distances");
                        coal_off += coal.is_none_or(|c| (c + depth).abs() > 1e-3) as usize;
                        (2 + (depth > 0.02) as usize, (d.distance + depth).abs())
                    }
                    None => (
                        curved as usize,
                        (d.distance - lookup("distances").unwrap()).abs(),
                    ),
                };
                worst[class] = worst[class].max(err);
                counted[class] += 1;
                assert!(
                    d.exact && err < [1e-9, 2e-5, 1e-6, 1e-3][class],
                    "{}: {a} - {b}: {} m, off by {err} m",
                    model.name,
                    d.distance
                );
            }
        }
    }
    println!(
        "separated: {} pairs without a cylinder, worst {:.2e} m, {} with one, worst {:.2e} m; \
         penetrating < 2 cm: {}, worst {:.2e} m, deeper: {}, worst {:.2e} m (coal's depth off by > 1 mm on {coal_off})",
        counted[0], worst[0], counted[1], worst[1], counted[2], worst[2], counted[3], worst[3]
    );
    assert!(counted.iter().all(|&n| n > 50), "{counted:?}");
}

/// The unit cube centred on the origin as 12 triangles.
fn unit_cube() -> Vec<stl_io::Triangle> {
    let corner = |i: usize| {
        stl_io::Vector::new([
            if i & 1 == 0 { -0.5 } else { 0.5 },
            if i & 2 == 0 { -0.5 } else { 0.5 },
            if i & 4 == 0 { -0.5 } else { 0.5 },
        ])
    };
    // Each face as two triangles of its four corners (winding is not read).
    let faces = [
        [0, 1, 3, 2],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 3, 7, 6],
        [0, 2, 6, 4],
        [1, 3, 7, 5],
    ];
    faces
        .iter()
        .flat_map(|f| [[f[0], f[1], f[2]], [f[0], f[2], f[3]]])
        .map(|t| stl_io::Triangle {
            normal: stl_io::Vector::new([0.0, 0.0, 0.0]),
            vertices: t.map(corner),
        })
        .collect()
}

/// A mesh is read as its convex hull, found beside the URDF file or through
/// `package://`: the bus as a binary STL unit cube scaled to its size gives
/// every pair the distance the box primitive gives, to 1e-9 m, on 20 random
/// configurations; a missing file, a `package://` with no such folder and a
/// flat mesh are errors naming the link and the file.
#[test]
fn a_mesh_is_read_as_its_convex_hull() {
    let dir = rfsr_tests::TempDir::new("mesh");
    let urdf_dir = dir.join("rfsr_description/urdf");
    std::fs::create_dir_all(dir.join("rfsr_description/meshes")).unwrap();
    std::fs::create_dir_all(&urdf_dir).unwrap();
    let mut file = std::fs::File::create(dir.join("rfsr_description/meshes/cube.stl")).unwrap();
    stl_io::write_stl(&mut file, unit_cube().iter()).unwrap();
    let text = std::fs::read_to_string(rfsr_common::model::default_urdf_path()).unwrap();
    let bus = r#"<collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.6 0.6 0.5"/></geometry>"#;
    assert!(text.contains(bus));
    let load = |filename: &str| {
        let mesh = format!(
            r#"<collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><mesh filename="{filename}" scale="0.6 0.6 0.5"/></geometry>"#
        );
        let path = urdf_dir.join("robot.urdf");
        std::fs::write(&path, text.replacen(bus, &mesh, 1)).unwrap();
        Model::from_urdf_file(&path)
    };
    let boxed = robot();
    let config = RunConfig::from_file(config_path("paper.toml")).unwrap();
    let roles = Roles::resolve(&config.task, &boxed, &config.physics.urdf).unwrap();
    let set_of = |m: &Model| collision_set(m, &roles, &config.reset.home_joints, &[]);
    let box_set = set_of(&boxed);
    for filename in [
        "../meshes/cube.stl",
        "package://rfsr_description/meshes/cube.stl",
    ] {
        let meshed = load(filename).unwrap_or_else(|e| panic!("{filename}: {e}"));
        let hull = meshed
            .colliders
            .iter()
            .find(|c| c.link == "satellite")
            .unwrap();
        assert!(matches!(&hull.shape, Shape::Convex { points } if points.len() == 8));
        let mesh_set = set_of(&meshed);
        assert_eq!(mesh_set.pairs().len(), box_set.pairs().len());
        let (mut a, mut b) = (box_set.scratch(), mesh_set.scratch());
        let mut data = Data::new(&boxed);
        let mut r = rng(3);
        let mut worst = 0.0f64;
        for _ in 0..20 {
            let mut q = boxed.neutral();
            for body in &boxed.bodies[1..] {
                q[body.idx_q] = r.random_range(-3.0..3.0);
            }
            forward_kinematics(&boxed, &mut data, q.as_slice());
            box_set.distances(&data.o_m_i, &Se3::identity(), f64::INFINITY, &mut a);
            mesh_set.distances(&data.o_m_i, &Se3::identity(), f64::INFINITY, &mut b);
            for (x, y) in a.pairs.iter().zip(&b.pairs) {
                worst = worst.max((x.distance - y.distance).abs());
            }
        }
        assert!(
            worst < 1e-9,
            "{filename}: the hull differs from the box by {worst} m"
        );
    }
    std::fs::write(dir.join("rfsr_description/meshes/flat.stl"), {
        let mut flat = Vec::new();
        let t = stl_io::Triangle {
            normal: stl_io::Vector::new([0.0, 0.0, 1.0]),
            vertices: [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]].map(stl_io::Vector::new),
        };
        stl_io::write_stl(&mut flat, [t].iter()).unwrap();
        flat
    })
    .unwrap();
    for (filename, says) in [
        ("../meshes/none.stl", "unable to open it"),
        (
            "package://other_description/cube.stl",
            "no folder named 'other_description'",
        ),
        ("../meshes/flat.stl", "no convex hull with a volume"),
    ] {
        let e = load(filename).expect_err(filename);
        // The message with its causes, as the command line prints it.
        let message = std::iter::successors(Some(&e as &dyn std::error::Error), |e| e.source())
            .map(ToString::to_string)
            .collect::<Vec<_>>()
            .join(": ");
        assert!(
            message.contains("link 'satellite'") && message.contains(says),
            "{filename}: {message}"
        );
    }
}
