//! Runs a fixed number of physics steps and dynamics calls, for instruction-count
//! profiling with `valgrind --tool=callgrind` (deterministic, unlike wall time on
//! a shared machine): `cargo build --release --example profile_step -p rfsr-common`.
use rfsr_common::dynamics::{aba, crba, forward_kinematics, rnea};
use rfsr_common::model::default_urdf_path;
use rfsr_common::{Data, Model, PhysicsConfig, Simulator, State};
use std::hint::black_box;

fn main() {
    let model = Model::from_urdf_file(default_urdf_path()).expect("robot loads");
    let mut s = State::neutral(&model);
    s.q[2] = rfsr_common::env::BASE_HEIGHT;
    for (k, b) in model.bodies[1..].iter().enumerate() {
        s.q[b.idx_q] = 0.3 * (k as f64 + 1.0).sin();
        s.v[b.idx_v] = if k < 3 { 40.0 } else { 0.5 } * (k as f64 * 0.7).cos();
    }
    let n: usize = std::env::var("N")
        .ok()
        .and_then(|x| x.parse().ok())
        .unwrap_or(10_000);
    let mut data = Data::new(&model);
    let tau = vec![0.1; model.nv];
    for _ in 0..n {
        data.invalidate_kinematics();
        forward_kinematics(&model, &mut data, black_box(s.q.as_slice()));
        data.invalidate_kinematics();
        black_box(aba(&model, &mut data, s.q.as_slice(), s.v.as_slice(), &tau));
        data.invalidate_kinematics();
        black_box(crba(&model, &mut data, s.q.as_slice()));
        data.invalidate_kinematics();
        black_box(rnea(
            &model,
            &mut data,
            s.q.as_slice(),
            s.v.as_slice(),
            &tau,
        ));
    }
    let mut sim = Simulator::new(model.clone(), PhysicsConfig::default());
    let mut u = vec![0.0; 9];
    for k in 0..n {
        let t = k as f64 / 240.0;
        for (j, x) in u.iter_mut().enumerate() {
            *x = if j < 3 { 40.0 } else { 0.5 } * (t * (0.5 + 0.1 * j as f64)).cos();
        }
        sim.step(&mut s, &u).expect("valid");
    }
    // Environment steps with random actions (drawn beforehand).
    let mut env =
        rfsr_common::env::Env::new(&rfsr_common::config::RunConfig::paper(), 0, 0).expect("env");
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let actions: Vec<f32> = (0..4096 * 9).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut obs = vec![0.0f32; env.obs_dim()];
    let t0 = std::time::Instant::now();
    let mut iters = [0usize; 12];
    for k in 0..n {
        let info = env.step(&actions[(k % 4096) * 9..][..9]).expect("valid");
        if info.terminated || info.truncated {
            env.reset();
        }
        env.observe(&mut obs);
        iters[env.simulator().last_motor_iterations().min(11)] += 1;
    }
    eprintln!(
        "env step {:.0} ns; motor iterations histogram {:?}",
        t0.elapsed().as_nanos() as f64 / n as f64,
        iters
    );
    println!("{} {}", s.q[0], obs[0]);
}
