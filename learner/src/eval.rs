//! `learner eval`: runs a trained policy (deterministic: the Gaussian's mean;
//! or sampled from the Gaussian, as in training) or the model-based baseline
//! for N episodes on the same starts, writes one CSV trajectory per episode and
//! returns the summary. What it counts of the capture lives in `grasp`.

mod figures;
mod grasp;

use crate::checkpoint::Checkpoint;
use anyhow::Context;
use figures::Figures;
use grasp::{GraspEnd, GraspTrack, StackSeries};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rfsr_common::collision::{CollisionSet, PairGroup};
use rfsr_common::config::RunConfig;
use rfsr_common::env::{BaselineController, Contact, Env, EnvError, StepInfo};
use rfsr_common::policy::Actor;
use rfsr_common::rl::RunningNormalizer;
use rfsr_common::rollout::normal;
use std::io::Write;
use std::path::Path;

pub use grasp::GraspSummary;

/// Who acts.
pub enum Controller {
    /// A trained policy and its normalizer.
    Policy(Actor, RunningNormalizer),
    /// A trained policy sampling its actions as the workers do in training
    /// (the mean plus `exp(log_std)` times standard normal noise; SB3's
    /// `deterministic=False`), from a random stream of each episode's seed:
    /// reproducible.
    Sampled(Actor, RunningNormalizer),
    /// The model-based baseline.
    Baseline,
}

/// The starts `learner eval` runs: with `randomize`, the config's `[reset]`
/// ranges (or, for a config without any, arm joints ±0.2 rad and the base
/// attitude up to 0.1 rad); without, the paper's fixed start. Always without
/// `task.base_limit`'s termination (a training device).
pub fn starts(mut config: RunConfig, randomize: bool) -> RunConfig {
    // The task, not the training's shaping: without the base-limit termination
    // a base past the bound shows as a violation, not as an ended episode.
    config.task.base_limit = f64::INFINITY;
    match (randomize, config.randomized()) {
        (true, true) => config,
        (true, false) => {
            let mut c = config;
            c.reset.joint_noise = 0.2;
            c.reset.base_attitude_noise = 0.1;
            c
        }
        (false, _) => config.fixed_start(),
    }
}

impl Controller {
    /// A policy from a checkpoint file (`learner eval --checkpoint`), or the
    /// baseline (`--controller baseline`).
    pub fn named(
        checkpoint: Option<&Path>,
        controller: Option<&str>,
    ) -> anyhow::Result<Controller> {
        match (checkpoint, controller) {
            (Some(path), _) => Controller::from_checkpoint(path),
            (None, Some("baseline")) => Ok(Controller::Baseline),
            (None, other) => {
                anyhow::bail!("unknown --controller {other:?} (expected \"baseline\")")
            }
        }
    }

    /// A policy from a checkpoint file.
    pub fn from_checkpoint(path: &Path) -> anyhow::Result<Controller> {
        let c = Checkpoint::load(path)?;
        Ok(Controller::Policy(c.actor(), c.normalizer()))
    }

    /// The same policy sampling its actions (`learner eval --stochastic`);
    /// the baseline has nothing to sample.
    pub fn sampled(self) -> anyhow::Result<Controller> {
        match self {
            Controller::Policy(actor, norm) | Controller::Sampled(actor, norm) => {
                Ok(Controller::Sampled(actor, norm))
            }
            Controller::Baseline => {
                anyhow::bail!("the baseline is deterministic: --stochastic needs a --checkpoint")
            }
        }
    }
}

/// The summary line of `learner eval`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Summary {
    /// Episodes run.
    pub episodes: usize,
    /// Starts skipped, not in `episodes`: no fixture within reach, or no
    /// client clear of the robot, in the reset's draws (e.g. a fixture
    /// drifting and spinning at the largest rates, `target.draw = "max"`).
    #[serde(skip_serializing_if = "is_zero")]
    pub unreachable_starts: usize,
    /// Fraction that reached the goal.
    pub success_rate: f64,
    /// Fraction that reached the goal with the base attitude error never above
    /// `task.base_bound` at any step (and, with `contact.check`, nothing
    /// touching at any step).
    pub clean_success_rate: f64,
    /// Mean steps of the successful episodes (NaN if none).
    pub mean_steps_to_goal: f64,
    /// Largest base attitude error over all episodes [rad].
    pub max_base_angle: f64,
    /// Mean over episodes of each episode's largest base attitude error [rad].
    pub mean_worst_base_angle: f64,
    /// Episodes whose base attitude error went above `task.base_bound` at any
    /// step.
    pub episodes_base_over_threshold: usize,
    /// Mean final position error [m].
    pub mean_final_position_error: f64,
    /// Fraction of all steps whose command the safety layer
    /// (`action.base_shield`) changed (0 without it).
    pub shielded_step_fraction: f64,
    /// With `contact.check`: what touched (absent without it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub contact: Option<ContactSummary>,
    /// With `[grasp]`: the captures (absent without it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub grasp: Option<GraspSummary>,
}

/// What `learner eval` counts of contact (`contact.check`).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct ContactSummary {
    /// Episodes with a penetration at any physics step.
    pub episodes: usize,
    /// Of those, per pair group (`arm_base`, `arm_self`, `client`).
    pub by_group: std::collections::BTreeMap<String, usize>,
    /// The deepest penetration of any episode [m].
    pub deepest: f64,
    /// Episodes by the pair of their deepest penetration (`a - b`).
    pub by_pair: std::collections::BTreeMap<String, usize>,
    /// Starts drawn again because they touched, over all episodes.
    pub start_redraws: u64,
    /// Targets drawn again because the client (`[client]`) would touch the
    /// robot at the start or sweep into its bus, over all episodes.
    pub client_redraws: u64,
}

/// Columns of the per-episode CSV: the errors [m, rad], tool and target
/// position [m, world], base position [m] and quaternion, the controller's
/// action `a*` (as it came out of the policy or the baseline), the joint
/// torques `tau*` [N m] and angles `q*` [rad] (URDF order), and the command
/// the motors got `u*` (clipped, after the safety layer).
/// The per-episode CSV's header for a robot of `actions` actions and `joints`
/// joints: step, errors, tool and target, base pose, then the actions (`a`),
/// the joint torques (`tau`, model order), the joint angles (`q`) and the
/// commands the motors got (`u`).
fn header(actions: usize, joints: usize) -> String {
    let mut h = String::from(
        "step,e_p,e_ee,e_b,ee_x,ee_y,ee_z,target_x,target_y,target_z,base_x,base_y,base_z,\
         base_qx,base_qy,base_qz,base_qw",
    );
    for (name, n) in [
        ("a", actions),
        ("tau", joints),
        ("q", joints),
        ("u", actions),
    ] {
        (0..n).for_each(|k| h.push_str(&format!(",{name}{k}")));
    }
    h
}

/// The per-episode CSV's last columns with `contact.check`: the step's
/// smallest distance of each pair group [m] (at least `contact.cutoff`
/// where none is closer, `inf` for a group without pairs) and its deepest
/// penetration [m] (0: none).
const CONTACT_COLUMNS: &str = ",d_arm_base,d_arm_self,d_client,contact_depth";

/// Runs `episodes` episodes with seeds `seed, seed+1, ...` (same starts for any
/// controller); with `out`, writes `episode_<k>.csv` there and the paper's figures
/// 4-9 (`fig4_ee_position.png` ... `fig9_joint_commands.png`), the tracking error
/// (`fig10_tracking_error.png`), the paths (`fig11_paths.png`) and, with
/// `[grasp]`, the stack's rate and the wheels' momentum (`fig12_stack.png`,
/// `fig13_wheel_momentum.png`) for the first episode.
pub fn evaluate(
    config: &RunConfig,
    controller: &Controller,
    episodes: usize,
    seed: u64,
    out: Option<&Path>,
) -> anyhow::Result<Summary> {
    check_observation(config, controller)?;
    if let Some(dir) = out {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("unable to create {}", dir.display()))?;
    }
    let mut tally = Tally::default();
    let mut recording = out.map(|_| Recording::new());
    // The sampled policy's standard deviation per entry (action units).
    let std: Vec<f32> = match controller {
        Controller::Sampled(actor, _) => actor.log_std_values().iter().map(|l| l.exp()).collect(),
        _ => Vec::new(),
    };
    for ep in 0..episodes {
        let csv = out.map(|dir| dir.join(format!("episode_{ep}.csv")));
        let record = if ep == 0 { recording.as_mut() } else { None };
        let Some((info, worst, steps)) = run_episode(
            config,
            controller,
            &std,
            seed + ep as u64,
            csv.as_deref(),
            record,
            &mut tally,
        )?
        else {
            tally.unreachable += 1;
            continue;
        };
        tally.end_episode(&info, worst, steps, config.task.base_bound);
    }
    anyhow::ensure!(
        tally.unreachable < episodes.max(1),
        "unable to evaluate since no start of the {episodes} could be drawn: no fixture within \
         reach, or no client clear of the robot (see `learner eval` on one seed for the key)"
    );
    if let (Some(dir), Some(recording)) = (out, recording) {
        recording.write(config, dir);
    }
    Ok(tally.summary(episodes - tally.unreachable))
}

/// A policy must take this config's observation.
fn check_observation(config: &RunConfig, controller: &Controller) -> anyhow::Result<()> {
    if let Controller::Policy(_, norm) | Controller::Sampled(_, norm) = controller {
        let want = rfsr_common::env::obs_dim(config);
        anyhow::ensure!(
            norm.mean.len() == want,
            "the policy takes {} observations but this config gives {want} \
             (observation.kind {:?}): evaluate it with the config it was trained on",
            norm.mean.len(),
            config.observation.kind
        );
    }
    Ok(())
}

/// One episode from the environment seed `seed` to its end: each step's row
/// into `csv` where given, the figures' series and frames into `record`
/// where given, the step counts into `tally`. Returns the last step's info,
/// the largest base error of any physics step and the episode's steps;
/// `None` where the start cannot be drawn (no fixture within reach, or no
/// client clear of the robot, in the reset's tries).
fn run_episode(
    config: &RunConfig,
    controller: &Controller,
    std: &[f32],
    seed: u64,
    csv: Option<&Path>,
    mut record: Option<&mut Recording>,
    tally: &mut Tally,
) -> anyhow::Result<Option<(StepInfo, f64, u32)>> {
    let mut env = match Env::new(config, seed, 0) {
        Err(EnvError::Unreachable { .. }) => return Ok(None),
        built => built.context("unable to build the environment")?,
    };
    let mut baseline = BaselineController::new(&env);
    let mut obs = vec![0.0f32; env.obs_dim()];
    // The sampled policy's noise: its own stream of the episode's seed.
    let mut noise = ChaCha8Rng::seed_from_u64(seed);
    noise.set_stream(1);
    let mut worst = env.errors().base;
    let mut contact = Contact::NONE;
    let mut grasp = GraspTrack::default();
    let mut csv = match csv {
        Some(path) => Some(std::io::BufWriter::new(std::fs::File::create(path)?)),
        None => None,
    };
    if let Some(w) = csv.as_mut() {
        let mut h = header(env.action_dim(), env.torques().len());
        if env.collision_set().is_some() {
            h.push_str(CONTACT_COLUMNS);
        }
        if env.grasp_status().is_some() {
            h.push_str(&grasp::columns(&env));
        }
        writeln!(w, "{h}")?;
    }
    loop {
        let action: Vec<f32> = match controller {
            Controller::Baseline => baseline.action(&mut env),
            Controller::Policy(actor, norm) => {
                env.observe(&mut obs);
                rfsr_common::policy::mean_action(actor, norm, &mut obs)
            }
            Controller::Sampled(actor, norm) => {
                env.observe(&mut obs);
                let mean = rfsr_common::policy::policy_mean(actor, norm, &mut obs);
                (0..mean.len())
                    .map(|j| (mean[j] + std[j] * normal(&mut noise)).clamp(-1.0, 1.0))
                    .collect()
            }
        };
        let info = env.step(&action)?;
        let done = info.terminated || info.truncated;
        if let Some(r) = record.as_deref_mut() {
            r.record(&env, &action, done);
        }
        worst = worst.max(info.worst_base);
        contact.merge(&info.contact);
        if let Some(s) = env.grasp_status() {
            grasp.step(&s);
        }
        tally.step(&info);
        if let Some(w) = csv.as_mut() {
            let mut row = csv_row(&env, &info, &action);
            if env.collision_set().is_some() {
                row.extend(info.contact.smallest);
                row.push(info.contact.depth);
            }
            if let Some(status) = env.grasp_status() {
                grasp::row(&env, &status, &mut row);
            }
            let line: Vec<String> = row.iter().map(|x| format!("{x}")).collect();
            writeln!(w, "{}", line.join(","))?;
        }
        if done {
            if let Some(set) = env.collision_set() {
                tally.contact(&contact, set, &env);
            }
            if let Some(status) = env.grasp_status() {
                let end = GraspEnd {
                    status,
                    success: info.success,
                    steps: env.steps(),
                    rest_steps: env.rest_steps(),
                    dt: config.physics.dt,
                };
                tally
                    .grasp
                    .get_or_insert_with(GraspSummary::default)
                    .end_episode(&grasp, &end);
            }
            return Ok(Some((info, worst, env.steps())));
        }
    }
}

/// One row of the per-episode CSV ([`header`]'s columns).
fn csv_row(env: &Env, info: &StepInfo, action: &[f32]) -> Vec<f64> {
    let tool = env.tool_pose().trans;
    let (target, _) = env.target();
    let q = &env.state().q;
    let e = info.errors;
    let mut row = vec![
        env.steps() as f64,
        e.position,
        e.orientation,
        e.base,
        tool.x,
        tool.y,
        tool.z,
        target.x,
        target.y,
        target.z,
    ];
    row.extend_from_slice(&q.as_slice()[..7]);
    row.extend(action.iter().map(|&a| f64::from(a)));
    row.extend_from_slice(env.torques());
    // Joint angles [rad], URDF order (wheels, then the arm).
    row.extend_from_slice(&q.as_slice()[7..]);
    // The command the motors got: clipped, after the safety layer.
    row.extend_from_slice(env.applied_action());
    row
}

/// What the evaluation counts over its episodes, for the [`Summary`].
#[derive(Default)]
struct Tally {
    successes: usize,
    /// Successes whose base stayed within `task.base_bound` at every step and
    /// that touched nothing (with `contact.check`).
    clean: usize,
    /// Steps of the successful episodes, summed.
    steps_to_goal: f64,
    /// The largest base error of any step of any episode [rad].
    max_base: f64,
    /// Each episode's largest base error, summed [rad].
    worst_base_sum: f64,
    /// Episodes whose base passed `task.base_bound`.
    over: usize,
    /// Final position errors, summed [m].
    final_position_sum: f64,
    steps: u64,
    /// Steps whose command the safety layer changed.
    shielded: u64,
    /// With `contact.check`, what touched.
    contact: Option<ContactSummary>,
    /// Whether the episode ending now touched anything.
    touched: bool,
    /// With `[grasp]`, the captures.
    grasp: Option<GraspSummary>,
    /// Starts that could not be drawn (skipped).
    unreachable: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl Tally {
    fn step(&mut self, info: &StepInfo) {
        self.steps += 1;
        self.shielded += u64::from(info.shield > 0.0);
    }

    /// An episode's contact, merged over its steps; `set` names the pairs.
    fn contact(&mut self, c: &Contact, set: &CollisionSet, env: &Env) {
        let t = self.contact.get_or_insert_with(ContactSummary::default);
        t.start_redraws += u64::from(env.start_redraws());
        t.client_redraws += u64::from(env.client_redraws());
        self.touched = c.touching();
        if !c.touching() {
            return;
        }
        t.episodes += 1;
        t.deepest = t.deepest.max(c.depth);
        for (g, d) in PairGroup::ALL.iter().zip(c.smallest) {
            if d < 0.0 {
                *t.by_group.entry(g.name().to_string()).or_default() += 1;
            }
        }
        if let Some((a, b, _)) = c.pair {
            let name = format!("{} - {}", set.name(a.into()), set.name(b.into()));
            *t.by_pair.entry(name).or_default() += 1;
        }
    }

    /// An episode ended with `last`, its largest base error `worst`, after
    /// `steps` steps.
    fn end_episode(&mut self, last: &StepInfo, worst: f64, steps: u32, base_bound: f64) {
        if last.success {
            self.successes += 1;
            self.clean += usize::from(worst <= base_bound && !self.touched);
            self.steps_to_goal += f64::from(steps);
        }
        self.final_position_sum += last.errors.position;
        self.max_base = self.max_base.max(worst);
        self.worst_base_sum += worst;
        self.over += usize::from(worst > base_bound);
        self.touched = false;
    }

    fn summary(&self, episodes: usize) -> Summary {
        let n = episodes.max(1) as f64;
        Summary {
            episodes,
            unreachable_starts: self.unreachable,
            success_rate: self.successes as f64 / n,
            clean_success_rate: self.clean as f64 / n,
            mean_steps_to_goal: if self.successes > 0 {
                self.steps_to_goal / self.successes as f64
            } else {
                f64::NAN
            },
            max_base_angle: self.max_base,
            mean_worst_base_angle: self.worst_base_sum / n,
            episodes_base_over_threshold: self.over,
            mean_final_position_error: self.final_position_sum / n,
            shielded_step_fraction: self.shielded as f64 / self.steps.max(1) as f64,
            contact: self.contact.clone(),
            grasp: self.grasp.clone(),
        }
    }
}

/// The first episode as the figures show it: the paper's series and the
/// staging frames.
struct Recording {
    figures: Figures,
    stack: StackSeries,
    frames: Vec<rfsr_common::staging::Frame>,
    /// The physics step of the next frame.
    next_frame: u32,
}

impl Recording {
    fn new() -> Recording {
        Recording {
            figures: Figures::default(),
            stack: StackSeries::default(),
            frames: Vec::new(),
            next_frame: 1,
        }
    }

    /// After a step: the series, and a frame every 10 physics steps (from the
    /// first) and at the end.
    fn record(&mut self, env: &Env, action: &[f32], done: bool) {
        self.figures.record(env, action);
        self.stack.record(env);
        if env.steps() >= self.next_frame || done {
            self.next_frame = env.steps() + 10;
            let (target, _) = env.target();
            self.frames.push(rfsr_common::staging::Frame {
                step: env.steps(),
                q: env.state().q.as_slice().to_vec(),
                target: [target.x, target.y, target.z],
                client: env.target_client_centre().map(Into::into),
                client_frame: env.client().map(|_| env.client_frame()),
                held: env.grasped(),
            });
        }
    }

    /// Figures 4-9, the staging figure and the GIF into `dir` (a warning on
    /// stderr for what cannot be drawn: the trajectories stand without them).
    fn write(&self, config: &RunConfig, dir: &Path) {
        if let Err(e) = self.figures.write(dir).and_then(|()| self.stack.write(dir)) {
            eprintln!("warning: no figure plots: {e:#}");
        }
        let staged = rfsr_common::staging::Staging::new(config).and_then(|mut s| {
            s.figure(&self.frames, &dir.join("staging.png"))?;
            s.gif(&self.frames, &dir.join("episode.gif"))
        });
        if let Err(e) = staged {
            eprintln!("warning: no staging figure / GIF: {e:#}");
        }
    }
}
