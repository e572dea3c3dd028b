//! Scans folded arm home poses for one from which the *greedy* way to the target
//! works: damped-least-squares descent of the tool's pose error in small steps,
//! joint angles clamped to their URDF limits, base held at its start. PPO with a
//! dense reward follows roughly that gradient early on; from the default home pose
//! the descent drives the elbow into its +pi limit and stalls about 0.6 m short,
//! which is where every policy trained from it stalled too (docs/RESULTS.md).
//!
//! `cargo run --release --example home_scan -p rfsr-common [-- configs/paper.toml]`
//! prints one line per candidate at least 0.5 m from the target: the pose, its start
//! errors and where the descent ends (position [m], orientation [rad]).
use nalgebra::{DMatrix, DVector, Matrix6, Vector6};
use rfsr_common::dynamics::{forward_kinematics, frame_jacobian, frame_placement, ReferenceFrame};
use rfsr_common::env::{Env, EnvConfig};
use rfsr_common::spatial::{Motion, Se3};
use rfsr_common::Data;

/// Descent step cap [rad] and damping of the least squares.
const STEP: f64 = 0.01;
const LAMBDA: f64 = 0.05;
const ITERATIONS: usize = 3000;

fn main() {
    let path = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "configs/paper.toml".into());
    let base = EnvConfig::from_file(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let grid = [
        -2.4, -2.0, -1.6, -1.2, -0.8, -0.4, 0.0, 0.4, 0.8, 1.2, 1.6, 2.0, 2.4,
    ];
    println!("home_joints | start e_p [m] e_ee [rad] | descent end e_p [m] e_ee [rad]");
    for &lift in &[-2.4, -2.0, -1.6, -1.2, -0.8] {
        for &elbow in &grid {
            for &wrist1 in &grid {
                let mut config = base.clone();
                config.reset.home_joints = [0.0, lift, elbow, wrist1, 0.0, 0.0];
                let env = Env::new(&config, 0, 0).expect("env builds");
                let start = env.errors();
                if start.position < 0.5 {
                    continue;
                }
                let (p, o) = descend(&env);
                println!(
                    "{:?} | {:.3} {:.3} | {:.3} {:.3}",
                    config.reset.home_joints, start.position, start.orientation, p, o
                );
            }
        }
    }
}

/// Greedy descent from `env`'s start; returns the final position and orientation
/// errors.
fn descend(env: &Env) -> (f64, f64) {
    let model = env.model();
    let mut data = Data::new(model);
    let mut q = env.state().q.clone();
    let (p, r) = env.target();
    let target = Se3::from_quaternion(&r, p);
    let arm: Vec<usize> = env.action_joints()[3..].to_vec();
    let mut j = DMatrix::zeros(6, model.nv);
    let mut errors = (f64::INFINITY, f64::INFINITY);
    for _ in 0..ITERATIONS {
        forward_kinematics(model, &mut data, q.as_slice());
        let m = frame_placement(model, &data, env.tool_frame());
        let rot = Se3::new(target.rot * m.rot.transpose(), nalgebra::Vector3::zeros())
            .log()
            .ang;
        let e = Motion::new(target.trans - m.trans, rot);
        errors = (e.lin.norm(), e.ang.norm());
        if errors.0 < 0.01 && errors.1 < 0.01 {
            break;
        }
        frame_jacobian(
            model,
            &data,
            env.tool_frame(),
            ReferenceFrame::LocalWorldAligned,
            &mut j,
        );
        let jj = DMatrix::from_fn(6, arm.len(), |row, c| {
            j[(row, model.bodies[arm[c] + 1].idx_v)]
        });
        let a: Matrix6<f64> = Matrix6::from_iterator((&jj * jj.transpose()).iter().copied())
            + Matrix6::identity() * (LAMBDA * LAMBDA);
        let y = a
            .cholesky()
            .expect("damped system is SPD")
            .solve(&Vector6::from_column_slice(e.to_vector().as_slice()));
        let dq = jj.transpose() * DVector::from_column_slice(y.as_slice());
        let scale = (STEP / dq.amax().max(1e-12)).min(1.0);
        for (c, &k) in arm.iter().enumerate() {
            let body = &model.bodies[k + 1];
            let limits = body.limits;
            q[body.idx_q] = (q[body.idx_q] + scale * dq[c]).clamp(limits.lower, limits.upper);
        }
    }
    errors
}
