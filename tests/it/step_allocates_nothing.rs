//! The physics step, the dynamics algorithms and the environment batch step
//! allocate nothing once built (a counting global allocator sees zero allocations
//! in 2 000 physics steps with saturating motors, both integrators, and in 500
//! batch steps of 4 environments with auto-resets from wide, IK-checked
//! randomized starts (the fixed-base and the free-floating check) and the
//! base-attitude safety layer acting, on both shipped robots, and with every
//! draw of `configs/uncertain.toml` on: moving target, drawn robot, noise,
//! delay), and with the contact check on, through penetrations; and across
//! grasps, each episode's client joined to the tool and released.

use rfsr_common::dynamics::{aba, crba, rnea};
use rfsr_common::env::VecEnv;
use rfsr_common::{Data, Integrator, PhysicsConfig, Simulator, State};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Whether this thread's allocations count: only the test's own thread
    /// (the test harness's main thread allocates now and then while it waits,
    /// which made the count flaky, about 1 run in 6 on a loaded machine).
    static COUNTED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

fn count() {
    if COUNTED.try_with(std::cell::Cell::get).unwrap_or(false) {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
    }
}

// SAFETY-free wrapper: forwards to the system allocator and counts.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// One test in this binary, so no other test thread allocates meanwhile.
#[test]
fn step_and_algorithms_allocate_nothing() {
    // One test: the allocation counter is global, counting this thread.
    COUNTED.with(|c| c.set(true));
    physics_allocates_nothing();
    batch_step_allocates_nothing();
    grasps_allocate_nothing();
}

/// The physics step (both integrators, through the wheels' saturation) and
/// the three algorithms.
fn physics_allocates_nothing() {
    let model = rfsr_tests::robot();
    let mut data = Data::new(&model);
    let tau = vec![0.5; model.nv];
    for integrator in [Integrator::SemiImplicitEuler, Integrator::Rk4] {
        let mut sim = Simulator::new(
            model.clone(),
            PhysicsConfig {
                dt: 1.0 / 240.0,
                integrator,
                conserve_momentum: true,
            },
        );
        let mut s = State::neutral(&model);
        let mut targets = [0.0; 9];
        sim.step(&mut s, &targets).unwrap();
        let before = ALLOCATIONS.load(Ordering::SeqCst);
        for k in 0..2000 {
            // Wheels at +-600 rad/s saturate: the active-set path with faer runs too.
            let sign = if (k / 100) % 2 == 0 { 1.0 } else { -1.0 };
            targets[0] = 600.0 * sign;
            targets[4] = 0.5 * sign;
            sim.step(&mut s, &targets).unwrap();
            aba(&model, &mut data, s.q.as_slice(), s.v.as_slice(), &tau).unwrap();
            crba(&model, &mut data, s.q.as_slice());
            rnea(&model, &mut data, s.q.as_slice(), s.v.as_slice(), &tau);
        }
        let after = ALLOCATIONS.load(Ordering::SeqCst);
        assert_eq!(
            after - before,
            0,
            "{integrator:?}: {} allocations in 2000 steps",
            after - before
        );
    }
}

/// The batch step on both robots, with every draw, the safety layer and the
/// contact check.
fn batch_step_allocates_nothing() {
    // The batch step with auto-resets every 25 steps (each reset draws and
    // IK-checks targets): the fixed-base check, then the free-floating one
    // with each command held for 5 physics steps (`action.repeat`).
    // Both robots: the rfsr robot (3 wheels, 6 joints) and the Panda robot
    // (4 wheels, 7 joints, its redundancy resolved in every IK check).
    // Then with every draw on (configs/uncertain.toml: the moving fixture
    // checked along the episode, the robot drawn and rescaled at each reset,
    // noisy sensing, delayed commands), on both robots.
    let uncertain = || rfsr_tests::shipped_config("uncertain");
    for (free_floating, panda, everything, contact) in [
        (false, false, false, false),
        (true, false, false, false),
        (false, true, false, false),
        (true, true, false, false),
        (true, false, true, false),
        (true, true, true, false),
        (false, false, false, true),
        (false, true, false, true),
    ] {
        let repeat = if free_floating { 5 } else { 1 };
        let mut c = match (panda, everything) {
            (false, false) => rfsr_tests::wide_config(),
            (true, false) => rfsr_tests::panda_config(),
            (false, true) => uncertain(),
            (true, true) => {
                // The Panda robot with the uncertain task's draws.
                let (mut p, u) = (rfsr_tests::panda_config(), uncertain());
                (p.target, p.robot, p.sensing) = (u.target, u.robot, u.sensing);
                p.task.hold_time = u.task.hold_time;
                p.observation.target_velocity = true;
                p
            }
        };
        // With contact: longer episodes at full speed, to reach penetrations.
        c.task.max_steps = if contact { 480 } else { 25 };
        // The safety layer on, tight enough to act.
        c.action.base_shield = 0.05;
        c.reset.free_floating_reach = free_floating;
        c.action.repeat = repeat;
        // Every pair's distance after every physics step, penetrations
        // (EPA) among them, the episodes going on through them.
        c.contact.check = contact;
        c.contact.on_contact = rfsr_common::config::ContactRule::Continue;
        c.validate().unwrap();
        let mut v = VecEnv::new(&c, 0..4, 5).unwrap();
        let actions = vec![if contact { 1.0f32 } else { 0.4 }; 4 * c.action_dim()];
        v.step(&actions).unwrap();
        let mut episodes = 0;
        // With contact, batch steps with a penetration among them (EPA gives
        // its depth, its buffers grown when the check was built).
        let mut in_contact = 0;
        let before = ALLOCATIONS.load(Ordering::SeqCst);
        for _ in 0..500 {
            v.step(&actions).unwrap();
            episodes += v.finished.len();
            in_contact += usize::from(v.contact.iter().any(|c| c.touching()));
        }
        let after = ALLOCATIONS.load(Ordering::SeqCst);
        if contact {
            assert!(
                in_contact > 50,
                "{in_contact} of 500 steps with a penetration"
            );
        }
        let expected = 4 * 500 / c.task.max_steps as usize * repeat as usize;
        assert_eq!(episodes, expected, "resets happened");
        assert_eq!(
            after - before,
            0,
            "{} allocations in 500 batch steps (free-floating check: {free_floating}, Panda: {panda}, every draw: {everything}, contact: {contact})",
            after - before
        );
    }
}

/// The env step across grasps.
fn grasps_allocate_nothing() {
    // Across grasps (configs/mission.toml): each episode closes the
    // gripper, steps the held stack, and resets (the robot put back).
    let mission = rfsr_tests::shipped_config("mission");
    let mut env = rfsr_common::env::Env::new(&mission, 0, 0).unwrap();
    let action = vec![0.3f32; env.action_dim()];
    env.step(&action).unwrap();
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    let mut grasps = 0;
    for _ in 0..10 {
        env.reset();
        env.step(&action).unwrap();
        grasps += usize::from(env.close_grasp().unwrap().is_some());
        for _ in 0..20 {
            env.step(&action).unwrap();
        }
    }
    let after = ALLOCATIONS.load(Ordering::SeqCst);
    assert_eq!(grasps, 10);
    assert_eq!(
        after - before,
        0,
        "{} allocations across 10 grasps",
        after - before
    );
}
