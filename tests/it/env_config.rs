//! The run config and the robot's roles as the environment reads them: the
//! paper's file states the documented defaults, `extends` chains files, and
//! a bad key or joint role is an error that names it.

use rfsr_common::config::{ConfigError, RunConfig};
use rfsr_common::env::{Env, EnvError};
use std::path::Path;

#[test]
fn paper_config_is_the_default_setup() {
    let c = rfsr_tests::shipped_config("paper");
    let mut d = RunConfig::paper();
    d.physics.urdf = c.physics.urdf.clone();
    // What it sets otherwise (tuned, documented): the action scaling and the
    // learning-rate schedule (docs/RESULTS.md §1).
    assert_eq!((c.action.wheel_speed, c.action.joint_speed), (60.0, 2.0));
    d.action = c.action.clone();
    assert_eq!(c.ppo.lr_schedule, rfsr_common::config::LrSchedule::LinearKl);
    d.ppo.lr_schedule = c.ppo.lr_schedule;
    assert_eq!(c, d, "configs/paper.toml states the documented defaults");
    assert!(
        Env::new(&c, 0, 0).unwrap().errors().position >= 0.5,
        "the task: start >= 0.5 m"
    );
    assert!(c.physics.urdf.exists());
}

#[test]
fn config_extends_another_file() {
    let dir = rfsr_tests::TempDir::new("extends");
    let sub = dir.join("sub");
    std::fs::create_dir_all(&sub).unwrap();
    let urdf = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/rfsr.urdf");
    std::fs::copy(&urdf, dir.join("robot.urdf")).unwrap();
    std::fs::write(
        dir.join("base.toml"),
        "[physics]\nurdf = \"robot.urdf\"\n[reward]\nkind = \"log\"\nthreshold = 0.4\n",
    )
    .unwrap();
    std::fs::write(
        sub.join("child.toml"),
        "extends = \"../base.toml\"\n[reward]\nthreshold = 0.5\n[ppo]\nseed = 3\n",
    )
    .unwrap();
    let c = RunConfig::from_file(sub.join("child.toml")).unwrap();
    assert_eq!(
        c.reward.kind,
        rfsr_common::config::RewardKind::Log,
        "from the base"
    );
    assert_eq!((c.reward.threshold, c.ppo.seed), (0.5, 3), "from the child");
    assert_eq!(
        c.reward.penalty_scale,
        RunConfig::default().reward.penalty_scale
    );
    // The URDF is resolved against the folder of the file that names it.
    assert_eq!(
        c.physics.urdf,
        std::fs::canonicalize(dir.join("robot.urdf")).unwrap()
    );
    // An unknown key in the child: the child file and its line are named.
    std::fs::write(
        sub.join("bad.toml"),
        "extends = \"../base.toml\"\n[reward]\nthresh = 1\n",
    )
    .unwrap();
    let e = RunConfig::from_file(sub.join("bad.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("bad.toml") && e.contains("thresh") && e.contains("line 3"),
        "{e}"
    );
    // A cycle ends with an error, not a stack overflow.
    std::fs::write(dir.join("a.toml"), "extends = \"b.toml\"\n").unwrap();
    std::fs::write(dir.join("b.toml"), "extends = \"a.toml\"\n").unwrap();
    let e = RunConfig::from_file(dir.join("a.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("8 files deep"), "{e}");
}

#[test]
fn config_errors_name_the_key() {
    let e = RunConfig::from_toml_str("[task]\nmax_stepz = 3\n").unwrap_err();
    assert!(
        matches!(e, ConfigError::Parse { .. }) && e.to_string().contains("max_stepz"),
        "{e}"
    );
    assert!(e.to_string().contains("line 2"), "{e}");
    let e = RunConfig::from_toml_str("[reward]\nthreshold = \"high\"\n").unwrap_err();
    assert!(e.to_string().contains("threshold"), "{e}");
    let e = RunConfig::from_toml_str("[action]\njoint_speed = -1.0\n").unwrap_err();
    assert!(
        matches!(
            e,
            ConfigError::OutOfRange {
                key: "action.joint_speed",
                ..
            }
        ),
        "{e}"
    );
    let e = RunConfig::from_toml_str("[reset]\ntarget_position_noise = 0.1\n").unwrap_err();
    assert!(
        matches!(
            e,
            ConfigError::OutOfRange {
                key: "observation.kind",
                ..
            }
        ),
        "{e}"
    );
    let e = RunConfig::from_file("/no/such.toml").unwrap_err();
    assert!(e.to_string().contains("/no/such.toml"), "{e}");
}

/// The robot's roles are checked against its URDF, each error naming the key:
/// a joint it lacks, a wheel off the base, wheel axes that do not span 3-D,
/// a tool frame no arm joint moves; and against each other in the config:
/// one home angle per arm joint, no joint in two roles.
#[test]
fn role_errors_name_the_key() {
    let role = |c: &RunConfig| {
        let e = Env::new(c, 0, 0).unwrap_err();
        match e {
            EnvError::Role(r) => (r.key.clone(), format!("{r}")),
            other => panic!("not a role error: {other}"),
        }
    };
    let mut c = rfsr_tests::shipped_config("paper");
    c.task.arm_joints[5] = "wrist_9_joint".into();
    let (key, msg) = role(&c);
    assert_eq!(key, "task.arm_joints[5]", "{msg}");
    assert!(
        msg.contains("wrist_9_joint") && msg.contains("rfsr.urdf"),
        "{msg}"
    );
    let mut c = rfsr_tests::shipped_config("paper");
    c.task.tool_frame = "rw_x_link".into();
    let (key, msg) = role(&c);
    assert_eq!(key, "task.tool_frame", "{msg}");
    assert!(msg.contains("off the arm chain"), "{msg}");
    let mut c = rfsr_tests::shipped_config("paper");
    c.task.wheel_joints[2] = "wrist_3_joint".into();
    c.task.arm_joints.pop();
    c.reset.home_joints.pop();
    c.validate().unwrap();
    let (key, msg) = role(&c);
    assert_eq!(key, "task.wheel_joints[2]", "{msg}");
    assert!(msg.contains("not mounted on the base"), "{msg}");
    // Two wheels about the base's x axis: the base cannot be turned about y.
    let dir = rfsr_tests::TempDir::new("roles");
    let urdf = std::fs::read_to_string(rfsr_common::model::default_urdf_path()).unwrap();
    let flat = urdf.replacen("<axis xyz=\"0 1 0\"/>", "<axis xyz=\"1 0 0\"/>", 1);
    assert_ne!(flat, urdf);
    let mut c = rfsr_tests::shipped_config("paper");
    c.physics.urdf = dir.join("flat.urdf");
    std::fs::write(&c.physics.urdf, flat).unwrap();
    let (key, msg) = role(&c);
    assert_eq!(key, "task.wheel_joints", "{msg}");
    assert!(msg.contains("do not span 3-D"), "{msg}");
    // Between keys of the config.
    let e = RunConfig::from_toml_str("[reset]\nhome_joints = [0.0, 0.1]\n").unwrap_err();
    assert!(
        matches!(
            e,
            ConfigError::OutOfRange {
                key: "reset.home_joints",
                ..
            }
        ),
        "{e}"
    );
    let e = RunConfig::from_toml_str("[task]\nwheel_joints = [\"a\", \"b\"]\n").unwrap_err();
    assert!(
        matches!(
            e,
            ConfigError::OutOfRange {
                key: "task.wheel_joints",
                ..
            }
        ),
        "{e}"
    );
    let e = RunConfig::from_toml_str(
        "[task]\nwheel_joints = [\"rw_x_joint\", \"rw_y_joint\", \"elbow_joint\"]\n",
    )
    .unwrap_err();
    assert!(
        e.to_string().contains("elbow_joint") && e.to_string().contains("one role"),
        "{e}"
    );
}

/// The Panda robot's sizes follow from its roles: 4 + 7 actions; an extended
/// observation of the paper's 14 + 7 entries, the target (7), the 7 joint
/// rates and the 4 wheel speeds; the wheels' axes in the pyramid (outer
/// products summing to 4/3 I); an action of the UR5's length is refused.
#[test]
fn panda_roles_size_the_task() {
    let c = rfsr_tests::panda_config();
    let env = Env::new(&c, 0, 0).unwrap();
    assert_eq!(env.action_dim(), 11);
    assert_eq!(env.roles().wheels, 4);
    assert_eq!(env.obs_dim(), rfsr_common::env::obs_dim(&c));
    assert_eq!(env.obs_dim(), 4 + 7 + 3 + 4 + 3 + 7 + 7 + 4);
    let axes = &env.roles().wheel_axes;
    let gram = axes * axes.transpose();
    let iso = nalgebra::Matrix3::identity() * (4.0 / 3.0);
    assert!((gram - iso).amax() < 1e-12, "{gram}");
    let err = Env::new(&c, 0, 0).unwrap().step(&[0.0; 9]).unwrap_err();
    assert!(err.to_string().contains("expected 11"), "{err}");
}
