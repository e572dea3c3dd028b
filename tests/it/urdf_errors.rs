//! Loading the robot: the shipped URDF becomes the expected model, and every kind
//! of malformed input is a typed error that names the element (and its line).

use rfsr_common::model::{default_urdf_path, JointKind};
use rfsr_common::{Model, ModelError};

#[test]
fn shipped_robot_loads_as_specified() {
    let m = rfsr_tests::robot();
    assert_eq!((m.nq, m.nv, m.n_joints()), (16, 15, 9));
    let joints: Vec<&str> = m.bodies[1..]
        .iter()
        .map(|b| b.joint_name.as_str())
        .collect();
    assert_eq!(
        joints,
        [
            "rw_x_joint",
            "rw_y_joint",
            "rw_z_joint",
            "shoulder_pan_joint",
            "shoulder_lift_joint",
            "elbow_joint",
            "wrist_1_joint",
            "wrist_2_joint",
            "wrist_3_joint"
        ],
        "URDF order"
    );
    // 20 (satellite) + 3 x 1.5 (wheels) + 20.9939 (UR5) kg.
    assert!((m.total_mass() - 45.4939).abs() < 1e-9);
    assert_eq!(m.frames.len(), 12);
    // base_link is merged into the satellite, ee_link into wrist_3.
    assert_eq!(m.frames[m.frame_id("base_link").unwrap()].body, 0);
    assert_eq!(
        m.bodies[m.frames[m.frame_id("ee_link").unwrap()].body].name,
        "wrist_3_link"
    );
    assert_eq!(m.bodies[4].limits.effort, 150.0);
    assert_eq!(m.bodies[1].limits.velocity, 600.0);
    assert!(matches!(m.bodies[1].kind, JointKind::Revolute { .. }));
    assert!(m.bodies[1].limits.upper.is_infinite());
    assert!(m
        .bodies
        .iter()
        .skip(1)
        .all(|b| b.parent.unwrap() < m.bodies.iter().position(|x| x.name == b.name).unwrap()));
}

const GOOD_LINK: &str = r#"<inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>"#;

fn link(name: &str) -> String {
    format!(r#"<link name="{name}">{GOOD_LINK}</link>"#)
}

fn joint(name: &str, kind: &str, parent: &str, child: &str) -> String {
    format!(
        r#"<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="5" velocity="2"/></joint>"#
    )
}

fn robot(parts: &[String]) -> String {
    format!(
        "<?xml version=\"1.0\"?>\n<robot name=\"t\">\n{}\n</robot>\n",
        parts.join("\n")
    )
}

fn load(text: &str) -> ModelError {
    Model::from_urdf_str(text).expect_err("must be rejected")
}

#[test]
fn a_minimal_chain_loads() {
    let m = Model::from_urdf_str(&robot(&[
        link("a"),
        link("b"),
        joint("j", "revolute", "a", "b"),
    ]))
    .unwrap();
    assert_eq!((m.nq, m.nv), (8, 7));
}

#[test]
fn missing_file_names_the_path() {
    let e = Model::from_urdf_file("/no/such/robot.urdf").unwrap_err();
    assert!(matches!(e.kind(), ModelError::Io(_)));
    assert!(e.to_string().contains("/no/such/robot.urdf"), "{e}");
    // The chain names the OS reason once, after the file.
    let chain = rfsr_common::error_chain(&e);
    assert_eq!(chain.matches("No such file").count(), 1, "{chain}");
}

#[test]
fn xml_error() {
    let e = load("<robot name=\"t\"><link name=\"a\"></robot>");
    assert!(matches!(e, ModelError::Xml { .. }), "{e}");
}

#[test]
fn more_than_one_root() {
    let e = load(&robot(&[link("a"), link("b")]));
    match e {
        ModelError::MultipleRoots { links } => assert_eq!(links, ["a", "b"]),
        other => panic!("{other}"),
    }
}

#[test]
fn a_loop_without_root() {
    let e = load(&robot(&[
        link("a"),
        link("b"),
        joint("j1", "revolute", "a", "b"),
        joint("j2", "revolute", "b", "a"),
    ]));
    assert!(matches!(e, ModelError::NoRoot), "{e}");
}

#[test]
fn a_loop_beside_the_root() {
    let e = load(&robot(&[
        link("r"),
        link("a"),
        link("b"),
        joint("j1", "revolute", "a", "b"),
        joint("j2", "revolute", "b", "a"),
    ]));
    match e {
        ModelError::Loop { link, line } => {
            assert!(link == "a" || link == "b");
            assert!(line == 4 || line == 5, "line {line}");
        }
        other => panic!("{other}"),
    }
}

#[test]
fn unknown_joint_type_names_joint_and_line() {
    let e = load(&robot(&[
        link("a"),
        link("b"),
        joint("elbow", "hinge", "a", "b"),
    ]));
    match e {
        ModelError::UnknownJointType { joint, kind, line } => {
            assert_eq!((joint.as_str(), kind.as_str(), line), ("elbow", "hinge", 5));
        }
        other => panic!("{other}"),
    }
}

#[test]
fn unsupported_joint_type() {
    let e = load(&robot(&[
        link("a"),
        link("b"),
        joint("slide", "prismatic", "a", "b"),
    ]));
    assert!(
        matches!(e, ModelError::UnsupportedJointType { ref joint, .. } if joint == "slide"),
        "{e}"
    );
}

#[test]
fn negative_mass_names_the_link() {
    let bad = r#"<link name="b"><inertial><mass value="-2"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>"#;
    let e = load(&robot(&[
        link("a"),
        bad.to_string(),
        joint("j", "revolute", "a", "b"),
    ]));
    match e {
        ModelError::NegativeMass { link, mass, line } => {
            assert_eq!((link.as_str(), mass, line), ("b", -2.0, 4))
        }
        other => panic!("{other}"),
    }
}

#[test]
fn inertia_not_positive_definite() {
    // Eigenvalues of [[0.1, 0.2], [0.2, 0.1]] include -0.1.
    let bad = r#"<link name="b"><inertial><mass value="1"/><inertia ixx="0.1" ixy="0.2" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>"#;
    let e = load(&robot(&[
        link("a"),
        bad.to_string(),
        joint("j", "revolute", "a", "b"),
    ]));
    assert!(
        matches!(e, ModelError::InertiaNotPositiveDefinite { ref link, .. } if link == "b"),
        "{e}"
    );
    assert!(e.to_string().contains("'b'"));
}

#[test]
fn unknown_link_reference() {
    let e = load(&robot(&[link("a"), joint("j", "revolute", "a", "ghost")]));
    assert!(
        matches!(e, ModelError::UnknownLink { ref link, .. } if link == "ghost"),
        "{e}"
    );
}

#[test]
fn two_parents() {
    let e = load(&robot(&[
        link("a"),
        link("b"),
        joint("j1", "revolute", "a", "b"),
        joint("j2", "revolute", "a", "b"),
    ]));
    assert!(
        matches!(e, ModelError::MultipleParents { ref link, .. } if link == "b"),
        "{e}"
    );
}

#[test]
fn missing_effort_limit() {
    let j = r#"<joint name="w" type="continuous"><parent link="a"/><child link="b"/><axis xyz="1 0 0"/></joint>"#;
    let e = load(&robot(&[link("a"), link("b"), j.to_string()]));
    assert!(
        matches!(e, ModelError::BadLimit { ref joint, field: "effort", .. } if joint == "w"),
        "{e}"
    );
}

#[test]
fn massless_moving_body() {
    let e = load(&robot(&[
        link("a"),
        "<link name=\"b\"/>".to_string(),
        joint("j", "revolute", "a", "b"),
    ]));
    assert!(
        matches!(e, ModelError::MasslessBody { ref link } if link == "b"),
        "{e}"
    );
}

#[test]
fn duplicate_names() {
    let e = load(&robot(&[link("a"), link("a")]));
    assert!(
        matches!(
            e,
            ModelError::DuplicateName {
                element: "link",
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn error_from_a_file_names_the_file() {
    let dir = rfsr_tests::TempDir::new("urdf-test");
    let path = dir.join("bad.urdf");
    std::fs::write(&path, robot(&[link("a"), link("b")])).unwrap();
    let e = rfsr_common::error_chain(&Model::from_urdf_file(&path).unwrap_err());
    assert!(
        e.contains("bad.urdf") && e.matches("more than one root").count() == 1,
        "each cause once: {e}"
    );
    assert!(default_urdf_path().exists());
}
