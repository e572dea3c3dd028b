//! `sim-worker bench`: single-thread timings of the dynamics algorithms, the
//! physics step and the environment step on the rfsr robot (also with the
//! safety layer, every draw, the contact check, and the mission before and
//! after the grasp). Progress goes to stderr, the figures as one
//! JSON object on the last line of stdout. Each figure is the median over
//! repeated batches of calls on a realistic moving state.

use crate::load_model;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use rfsr_common::config::RunConfig;
use rfsr_common::dynamics::{aba, crba, rnea};
use rfsr_common::env::Env;
use rfsr_common::{Data, Integrator, Model, PhysicsConfig, Simulator, State};
use std::hint::black_box;
use std::path::Path;
use std::time::{Duration, Instant};

/// Median time per call [ns] of `f`, over batches filling `budget`.
fn time_ns(budget: Duration, mut f: impl FnMut()) -> f64 {
    // Calibrate a batch of roughly 1 ms.
    let mut batch = 16usize;
    loop {
        let t = Instant::now();
        for _ in 0..batch {
            f();
        }
        if t.elapsed() > Duration::from_micros(1000) || batch > 1 << 24 {
            break;
        }
        batch *= 2;
    }
    let start = Instant::now();
    let mut samples = Vec::new();
    while start.elapsed() < budget || samples.len() < 5 {
        let t = Instant::now();
        for _ in 0..batch {
            f();
        }
        samples.push(t.elapsed().as_nanos() as f64 / batch as f64);
    }
    samples.sort_by(|a, b| a.total_cmp(b));
    samples[samples.len() / 2]
}

/// A moving state: folded arm, base tumbling slowly, wheels spinning.
fn bench_state(model: &Model) -> State {
    let mut s = State::neutral(model);
    s.q[2] = rfsr_common::env::BASE_HEIGHT;
    for (k, b) in model.bodies[1..].iter().enumerate() {
        s.q[b.idx_q] = 0.3 * (k as f64 + 1.0).sin();
        s.v[b.idx_v] = if k < 3 { 40.0 } else { 0.5 } * (k as f64 * 0.7).cos();
    }
    s.v[3] = 0.05;
    s.v[4] = -0.03;
    s.v[5] = 0.02;
    s
}

/// Sinusoidal, unsaturated joint-rate targets [rad/s] at step `k`.
fn targets(k: usize, out: &mut [f64]) {
    let t = k as f64 / 240.0;
    for (j, x) in out.iter_mut().enumerate() {
        *x = if j < 3 { 40.0 } else { 0.5 } * (t * (0.5 + 0.1 * j as f64)).cos();
    }
}

fn step_ns(model: &Model, config: PhysicsConfig, budget: Duration) -> f64 {
    let mut sim = Simulator::new(model.clone(), config);
    let start = bench_state(model);
    let mut s = start.clone();
    let mut u = vec![0.0; model.n_joints()];
    let mut k = 0usize;
    time_ns(budget, || {
        targets(k, &mut u);
        k += 1;
        if k % 2400 == 0 {
            s = start.clone(); // stay in the same regime
        }
        sim.step(&mut s, black_box(&u))
            .expect("bench state is valid");
    })
}

/// One environment of `config` stepped with uniform random actions (drawn
/// beforehand, so the figure is the environment's): step + observation +
/// reward, resets included. Returns the time per step [ns] and the share of
/// steps whose command the safety layer changed.
fn env_step_ns(config: &RunConfig, budget: Duration) -> anyhow::Result<(f64, f64)> {
    env_step_with(config, budget, 1.0, false).map(|(ns, shielded, _)| (ns, shielded))
}

/// [`env_step_ns`] with actions uniform in `[-amplitude, amplitude]` and,
/// where `held`, the client grasped at every reset (`[grasp]`); also
/// returns the share of steps that ended an episode.
fn env_step_with(
    config: &RunConfig,
    budget: Duration,
    amplitude: f32,
    held: bool,
) -> anyhow::Result<(f64, f64, f64)> {
    use rand::{Rng, SeedableRng};
    let mut env = Env::new(config, 0, 0)?;
    if held {
        env.close_grasp()?;
    }
    let (mut steps, mut shielded, mut ends) = (0u64, 0u64, 0u64);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let n = env.action_dim();
    let actions: Vec<f32> = (0..4096 * n)
        .map(|_| rng.random_range(-amplitude..=amplitude))
        .collect();
    let mut obs = vec![0.0f32; env.obs_dim()];
    let mut k = 0;
    let mut failure = None;
    let ns = time_ns(budget, || {
        let a = &actions[(k % 4096) * n..][..n];
        k += 1;
        match env.step(black_box(a)) {
            Ok(info) => {
                steps += 1;
                shielded += u64::from(info.shield > 0.0);
                if info.terminated || info.truncated {
                    ends += 1;
                    env.reset();
                    if held {
                        if let Err(e) = env.close_grasp() {
                            failure = Some(e);
                        }
                    }
                }
                env.observe(&mut obs);
                black_box(&obs);
            }
            Err(e) => failure = Some(e),
        }
    });
    match failure {
        Some(e) => Err(e.into()),
        None => Ok((
            ns,
            shielded as f64 / steps.max(1) as f64,
            ends as f64 / steps.max(1) as f64,
        )),
    }
}

/// `config` with every per-episode draw of `configs/uncertain.toml` on: the
/// drifting, tumbling target (its twist observed), the 0.5 s hold, the robot
/// drawn around the URDF's (the shield then predicts with the nominal
/// model), observation noise and a command delay of up to 2.
fn everything_on(mut c: RunConfig) -> RunConfig {
    c.observation.kind = rfsr_common::config::ObservationKind::Extended;
    c.observation.target_velocity = true;
    c.task.hold_time = 0.5;
    c.target.drift_speed = 0.02;
    c.target.spin_rate = 5.0;
    c.target.spin_radius = 0.1;
    let r = &mut c.robot;
    (
        r.base_mass,
        r.base_inertia,
        r.link_mass,
        r.wheel_inertia,
        r.effort,
    ) = (0.2, 0.2, 0.1, 0.1, 0.1);
    let s = &mut c.sensing;
    (
        s.position_noise,
        s.attitude_noise,
        s.joint_noise,
        s.rate_noise,
        s.velocity_noise,
    ) = (0.001, 0.005, 0.005, 0.005, 0.001);
    s.action_delay = 2;
    c
}

/// Cholesky factor + solve of an n x n SPD matrix: faer in place (runtime size,
/// caller scratch) and nalgebra with compile-time size N.
fn llt_ns<const N: usize>(m: &nalgebra::DMatrix<f64>, budget: Duration) -> (f64, f64) {
    let n = N;
    let sub = m.view((m.nrows() - n, m.ncols() - n), (n, n)).into_owned();
    let mut a = faer::Mat::<f64>::zeros(n, n);
    let mut rhs = faer::Mat::<f64>::zeros(n, 1);
    let req = llt::factor::cholesky_in_place_scratch::<f64>(n, faer::Par::Seq, Default::default());
    let mut buf = MemBuffer::new(req);
    let faer_ns = time_ns(budget, || {
        for i in 0..n {
            for j in 0..n {
                a[(i, j)] = sub[(i, j)];
            }
            rhs[(i, 0)] = 1.0;
        }
        let stack = MemStack::new(&mut buf);
        llt::factor::cholesky_in_place(
            a.as_mut(),
            Default::default(),
            faer::Par::Seq,
            stack,
            Default::default(),
        )
        .expect("SPD");
        let stack = MemStack::new(&mut buf);
        llt::solve::solve_in_place_with_conj(
            a.as_ref(),
            faer::Conj::No,
            rhs.as_mut(),
            faer::Par::Seq,
            stack,
        );
        black_box(&rhs);
    });
    let mut dynamic = Some(sub.clone());
    let mut rhs_dyn = nalgebra::DVector::<f64>::zeros(n);
    let dynamic_ns = time_ns(budget, || {
        let mut m = dynamic.take().expect("buffer");
        m.copy_from(&sub);
        rhs_dyn.fill(1.0);
        let c = nalgebra::Cholesky::new(m).expect("SPD");
        c.solve_mut(&mut rhs_dyn);
        black_box(&rhs_dyn);
        dynamic = Some(c.unpack());
    });
    eprintln!("bench: cholesky+solve {n}x{n} nalgebra dynamic (buffer reused) {dynamic_ns:.0} ns");
    let fixed: nalgebra::SMatrix<f64, N, N> = nalgebra::SMatrix::from_fn(|i, j| sub[(i, j)]);
    let ones = nalgebra::SVector::<f64, N>::repeat(1.0);
    let nalgebra_ns = time_ns(budget, || {
        let c = black_box(fixed).cholesky().expect("SPD");
        black_box(c.solve(&ones));
    });
    (faer_ns, nalgebra_ns)
}

/// Runs every measurement within about `seconds` and prints the JSON line.
pub fn run(urdf: Option<&Path>, seconds: f64) -> anyhow::Result<()> {
    anyhow::ensure!(
        seconds.is_finite() && seconds > 0.0,
        "unable to bench since --seconds must be > 0 (got {seconds})"
    );
    let model = load_model(urdf)?;
    let budget = Duration::from_secs_f64(seconds / 10.0);
    eprintln!(
        "bench: {} bodies, nv = {}, {seconds} s budget, one thread",
        model.bodies.len(),
        model.nv
    );
    let d = time_dynamics(&model, budget);
    let e = time_envs(budget)?;
    let l = time_llt(&model, budget);
    let out = serde_json::json!({
        "aba_ns": d.aba,
        "crba_ns": d.crba,
        "rnea_ns": d.rnea,
        "forward_kinematics_ns": d.fk,
        "step_ns": d.step,
        "physics_steps_per_s": 1e9 / d.step,
        "env_steps_per_s": 1e9 / e.plain,
        "env_steps_per_s_shielded": 1e9 / e.shielded,
        "env_steps_per_s_everything_on": 1e9 / e.everything,
        "env_steps_per_s_contact": 1e9 / e.contact,
        "env_steps_per_s_contact_every_pair": 1e9 / e.contact_every_pair,
        "env_steps_per_s_mission_approach": 1e9 / e.approach,
        "env_steps_per_s_mission_held": 1e9 / e.held,
        "step_no_momentum_correction_ns": d.step_plain,
        "step_rk4_ns": d.step_rk4,
        "llt15_faer_ns": l.faer15,
        "llt15_nalgebra_fixed_ns": l.nalgebra15,
        "llt9_faer_ns": l.faer9,
        "llt9_nalgebra_fixed_ns": l.nalgebra9,
    });
    println!("{out}");
    Ok(())
}

/// The dynamics' times [ns per call].
struct DynamicsTimes {
    aba: f64,
    crba: f64,
    rnea: f64,
    fk: f64,
    step: f64,
    step_plain: f64,
    step_rk4: f64,
}

/// Times the algorithms and the physics step on `model`, printing them.
fn time_dynamics(model: &Model, budget: Duration) -> DynamicsTimes {
    let mut data = Data::new(model);
    let s = bench_state(model);
    let tau: Vec<f64> = (0..model.nv).map(|k| 0.1 * k as f64).collect();
    let (q, v) = (s.q.as_slice(), s.v.as_slice());
    // Warm up (CPU frequency, caches) before the first figure.
    step_ns(model, PhysicsConfig::default(), budget);
    // Each call includes its forward kinematics (the memo is cleared).
    let aba_ns = time_ns(budget, || {
        data.invalidate_kinematics();
        black_box(aba(model, &mut data, black_box(q), v, &tau));
    });
    let crba_ns = time_ns(budget, || {
        data.invalidate_kinematics();
        black_box(crba(model, &mut data, black_box(q)));
    });
    let rnea_ns = time_ns(budget, || {
        data.invalidate_kinematics();
        black_box(rnea(model, &mut data, black_box(q), v, &tau));
    });
    let fk_ns = time_ns(budget, || {
        data.invalidate_kinematics();
        rfsr_common::dynamics::forward_kinematics(model, &mut data, black_box(q));
    });
    eprintln!("bench: forward kinematics {fk_ns:.0} ns");
    eprintln!("bench: aba {aba_ns:.0} ns, crba {crba_ns:.0} ns, rnea {rnea_ns:.0} ns");
    let euler = PhysicsConfig::default();
    let step = step_ns(model, euler, budget);
    let step_plain = step_ns(
        model,
        PhysicsConfig {
            conserve_momentum: false,
            ..euler
        },
        budget,
    );
    let step_rk4 = step_ns(
        model,
        PhysicsConfig {
            integrator: Integrator::Rk4,
            ..euler
        },
        budget,
    );
    eprintln!("bench: step {step:.0} ns (without momentum correction {step_plain:.0} ns, rk4 {step_rk4:.0} ns)");
    DynamicsTimes {
        aba: aba_ns,
        crba: crba_ns,
        rnea: rnea_ns,
        fk: fk_ns,
        step,
        step_plain,
        step_rk4,
    }
}

/// The env steps' times [ns per step].
struct EnvTimes {
    plain: f64,
    contact: f64,
    contact_every_pair: f64,
    shielded: f64,
    everything: f64,
    approach: f64,
    held: f64,
}

/// Times the env step of the paper's config and its variants (contact,
/// the safety layer, every draw on) and the mission's, printing them.
fn time_envs(budget: Duration) -> anyhow::Result<EnvTimes> {
    let (env_ns, _) = env_step_ns(&RunConfig::paper(), budget)?;
    eprintln!("bench: env step {env_ns:.0} ns (random actions, with observation and reward)");
    let mut touching = RunConfig::paper();
    touching.contact.check = true;
    touching.contact.on_contact = rfsr_common::config::ContactRule::Continue;
    let (contact_ns, _) = env_step_ns(&touching, budget)?;
    touching.contact.cutoff = f64::INFINITY;
    let (contact_all_ns, _) = env_step_ns(&touching, budget)?;
    eprintln!(
        "bench: env step with contact checked {contact_ns:.0} ns (broad phase at 0.1 m), {contact_all_ns:.0} ns (every pair's exact distance)"
    );
    let mut shielded = RunConfig::paper();
    shielded.action.base_shield = 0.12;
    let (shield_ns, share) = env_step_ns(&shielded, budget)?;
    eprintln!(
        "bench: env step with the safety layer at 0.12 rad {shield_ns:.0} ns ({:.0} % of the steps corrected)",
        share * 100.0
    );
    let (all_ns, all_share) = env_step_ns(&everything_on(shielded), budget)?;
    eprintln!(
        "bench: env step with every draw on (moving target, drawn robot, noise, delay, hold, shield) {all_ns:.0} ns ({:.0} % corrected)",
        all_share * 100.0
    );
    // The mission (configs/mission.toml: client body, contact, safety
    // layer, grasp) with small commands, before the grasp and with the
    // client held (closed where the tool is at each reset: the client still,
    // so that the joining takes no joint past its effort limit).
    let mut mission = RunConfig::from_file(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/mission.toml"),
    )?;
    mission.target.spin_rate = 0.0;
    mission.target.drift_speed = 0.0;
    let (approach_ns, _, approach_ends) = env_step_with(&mission, budget, 0.002, false)?;
    let (held_ns, _, held_ends) = env_step_with(&mission, budget, 0.002, true)?;
    eprintln!(
        "bench: mission env step {approach_ns:.0} ns before the grasp, {held_ns:.0} ns with the client held ({:.2}x; episodes ended per 1000 steps {:.2} and {:.2})",
        held_ns / approach_ns,
        approach_ends * 1e3,
        held_ends * 1e3
    );
    Ok(EnvTimes {
        plain: env_ns,
        contact: contact_ns,
        contact_every_pair: contact_all_ns,
        shielded: shield_ns,
        everything: all_ns,
        approach: approach_ns,
        held: held_ns,
    })
}

/// Cholesky factor and solve [ns]: faer against nalgebra's fixed sizes.
struct LltTimes {
    faer15: f64,
    nalgebra15: f64,
    faer9: f64,
    nalgebra9: f64,
}

/// Times the factorizations on sub-blocks of the mass matrix at the bench
/// state, printing them.
fn time_llt(model: &Model, budget: Duration) -> LltTimes {
    let mut data = Data::new(model);
    let s = bench_state(model);
    let q = s.q.as_slice();
    let m = crba(model, &mut data, q).clone();
    let (llt15_faer, llt15_nalgebra) = llt_ns::<15>(&m, budget);
    let (llt9_faer, llt9_nalgebra) = llt_ns::<9>(&m, budget);
    let (llt3_faer, llt3_nalgebra) = llt_ns::<3>(&m, budget);
    eprintln!(
        "bench: cholesky+solve 3x3 faer {llt3_faer:.0} ns / nalgebra fixed {llt3_nalgebra:.0} ns"
    );
    eprintln!("bench: cholesky+solve 15x15 faer {llt15_faer:.0} ns / nalgebra fixed {llt15_nalgebra:.0} ns; 9x9 {llt9_faer:.0} / {llt9_nalgebra:.0} ns");
    LltTimes {
        faer15: llt15_faer,
        nalgebra15: llt15_nalgebra,
        faer9: llt9_faer,
        nalgebra9: llt9_nalgebra,
    }
}
