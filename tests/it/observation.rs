//! The observation is declared once ([`ObsLayout`]): a group the layout
//! gains reaches every view of the observation. Turning each optional group
//! on in turn, the layout's length, the env's `obs_dim`, `obs_names` (what
//! an exported policy's metadata carries), what `observe` writes and the
//! learner's [`ObsBounds`] all grow by exactly that group at its offset, and
//! every other group's entries are unchanged, moved past it; the noise draw
//! is one normal per layout slot whatever the options (so the stream does
//! not depend on them).

use rfsr_common::config::{ObservationKind, RunConfig};
use rfsr_common::env::{obs_dim, obs_names, Env, ObsBounds, ObsLayout, Quantity};

/// The paper's robot with a moving target (so the target's velocity can be
/// observed) and every sensing noise on.
fn base() -> RunConfig {
    let mut c = RunConfig::paper();
    c.observation.kind = ObservationKind::Extended;
    c.observation.target_velocity = true;
    c.target.drift_speed = 0.01;
    c.target.spin_rate = 1.0;
    c.target.spin_radius = 0.05;
    c.sensing.position_noise = 1e-3;
    c.sensing.attitude_noise = 1e-3;
    c.sensing.joint_noise = 1e-3;
    c.sensing.rate_noise = 1e-3;
    c.sensing.velocity_noise = 1e-3;
    c.validate().expect("the base config is valid");
    c
}

/// Every view of `config`'s observation after a few steps from seed 5.
struct Views {
    layout: ObsLayout,
    names: Vec<String>,
    obs: Vec<f32>,
    bounds: usize,
    noise: usize,
}

fn views(config: &RunConfig) -> Views {
    let mut env = Env::new(config, 5, 0).expect("env");
    let action = vec![0.3f32; env.action_dim()];
    for _ in 0..3 {
        env.step(&action).expect("step");
    }
    // Room past the end: observe must write exactly obs_dim entries.
    let mut obs = vec![f32::NAN; env.obs_dim() + 8];
    env.observe(&mut obs);
    assert!(obs[..env.obs_dim()].iter().all(|x| x.is_finite()));
    assert!(obs[env.obs_dim()..].iter().all(|x| x.is_nan()));
    obs.truncate(env.obs_dim());
    let bounds = ObsBounds::of(config).expect("bounds");
    bounds
        .check(&obs)
        .expect("the observation is within its bounds");
    let layout = env.layout().clone();
    assert_eq!(env.obs_dim(), layout.dim());
    assert_eq!(obs_dim(config), layout.dim());
    Views {
        names: obs_names(config),
        obs,
        bounds: bounds.len(),
        noise: env.snapshot().noise.len(),
        layout,
    }
}

#[test]
fn a_group_added_to_the_layout_reaches_every_view() {
    type Toggle = fn(&mut RunConfig);
    let toggles: [(Quantity, Toggle); 5] = [
        (Quantity::ArmRates, |c| c.observation.joint_rates = true),
        (Quantity::WheelSpeeds, |c| c.observation.wheel_speeds = true),
        (Quantity::ToolErrors, |c| c.observation.tool_errors = true),
        (Quantity::ContactDistances, |c| {
            c.observation.contact_distances = true;
            c.contact.check = true
        }),
        (Quantity::FineErrors, |c| {
            c.observation.fine_errors = vec![0.05, 0.1]
        }),
    ];
    let before_config = base();
    let before = views(&before_config);
    for (quantity, toggle) in toggles {
        let mut config = before_config.clone();
        toggle(&mut config);
        let after = views(&config);
        let g = after.layout.group(quantity);
        assert!(g.observed && !before.layout.group(quantity).observed);
        let (at, len) = (g.offset, g.len());
        assert!(len > 0, "{}", g.name);
        // Every view grows by the group, at its offset.
        assert_eq!(after.layout.dim(), before.layout.dim() + len, "{}", g.name);
        assert_eq!(after.names.len(), after.layout.dim());
        assert_eq!(after.bounds, after.layout.dim());
        assert_eq!(&after.names[at..at + len], g.names.as_slice());
        let mut without = after.names.clone();
        without.drain(at..at + len);
        assert_eq!(without, before.names, "{}", g.name);
        // The other groups report what they did (same noise, same state).
        let mut obs = after.obs.clone();
        obs.drain(at..at + len);
        assert_eq!(obs, before.obs, "{}", g.name);
        // One noise draw whatever is observed.
        assert_eq!(after.noise, before.noise);
        assert_eq!(after.noise, after.layout.noise_len());
    }
}

#[test]
fn the_paper_observation_is_its_five_groups() {
    let config = RunConfig::paper();
    let layout = ObsLayout::new(&config);
    let observed: Vec<_> = layout.observed().map(|g| g.name).collect();
    assert_eq!(
        observed,
        [
            "base_attitude",
            "arm_angles",
            "tool_position",
            "tool_attitude",
            "base_rate"
        ]
    );
    // 4 + 6 + 3 + 4 + 3 for the UR5.
    assert_eq!(layout.dim(), 20);
    assert_eq!(views(&config).noise, 0, "perfect sensing draws nothing");
}
