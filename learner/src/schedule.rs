//! The learning rate over a run: one type, [`LearningRate`], carries the rate
//! and whatever its schedule remembers, and applies the schedule's rule at the
//! points of an update where it acts. The rules themselves are
//! [`LrSchedule`]'s (`ppo.lr_schedule`, documented there once).

use rfsr_common::config::{LrSchedule, PpoSection};

/// The lowest factor `"linear_kl"` takes the linear rate down to.
pub const MIN_LR_FACTOR: f64 = 1e-3;

/// The rate an update steps Adam with, and its schedule's state.
#[derive(Clone, Debug, PartialEq)]
pub struct LearningRate {
    schedule: LrSchedule,
    /// `ppo.learning_rate`: the constant rate, or where the linear ones start.
    base: f64,
    /// `ppo.total_steps`: where the linear ones reach 0.
    total_steps: u64,
    /// `ppo.target_kl`.
    target_kl: f64,
    /// The current rate.
    rate: f64,
    /// What `"linear_kl"` multiplies the linear rate by, in
    /// [`MIN_LR_FACTOR`, 1]; 1 under the other schedules.
    factor: f64,
}

impl LearningRate {
    /// A run's start: the base rate, the factor at 1.
    pub fn new(config: &PpoSection) -> LearningRate {
        LearningRate {
            schedule: config.lr_schedule,
            base: config.learning_rate,
            total_steps: config.total_steps,
            target_kl: config.target_kl,
            rate: config.learning_rate,
            factor: 1.0,
        }
    }

    /// The current rate.
    pub fn rate(&self) -> f64 {
        self.rate
    }

    /// The `"linear_kl"` factor (1 under the other schedules).
    pub fn factor(&self) -> f64 {
        self.factor
    }

    /// Restores a resumed run's rate.
    pub fn set_rate(&mut self, rate: f64) {
        self.rate = rate;
    }

    /// Restores a resumed run's factor.
    pub fn set_factor(&mut self, factor: f64) {
        self.factor = factor;
    }

    /// Before an update, `done` env steps behind it: the linear schedules set
    /// the rate from the config's budget (not `--steps`, so a run stopped early
    /// or resumed follows the same rates); the others keep theirs.
    pub fn before_update(&mut self, done: u64) {
        let linear = matches!(self.schedule, LrSchedule::Linear | LrSchedule::LinearKl);
        if linear && self.total_steps > 0 {
            let left = 1.0 - (done.min(self.total_steps) as f64 / self.total_steps as f64);
            self.rate = self.base * left * self.factor;
        }
    }

    /// Whether a minibatch of approximate KL `kl` (before its step) ends the
    /// update unapplied: past 1.5 x `target_kl` (SB3's rule), except under
    /// `"adaptive_kl"`, where the KL is a target, not a stop.
    pub fn stops(&self, kl: f64) -> bool {
        self.schedule != LrSchedule::AdaptiveKl && kl > 1.5 * self.target_kl
    }

    /// After an epoch of mean minibatch KL `mean_kl` (none applied: no
    /// epoch): `"adaptive_kl"` ÷ 1.5 above twice the target, x 1.5 below half
    /// of it, within [1e-5, 1e-2].
    pub fn after_epoch(&mut self, mean_kl: Option<f64>) {
        let (LrSchedule::AdaptiveKl, Some(kl)) = (self.schedule, mean_kl) else {
            return;
        };
        let target = self.target_kl;
        if kl > 2.0 * target {
            self.rate = (self.rate / 1.5).max(1e-5);
        } else if kl < target / 2.0 && kl > 0.0 {
            self.rate = (self.rate * 1.5).min(1e-2);
        }
    }

    /// After an update that the KL stop ended (`stopped`) or not, its last
    /// minibatch's KL `last_kl`: `"linear_kl"`'s factor ÷ 1.5 after a stop,
    /// x 1.5 (to at most 1) after a full update under half the target.
    pub fn after_update(&mut self, stopped: bool, last_kl: f64) {
        if self.schedule != LrSchedule::LinearKl {
            return;
        }
        if stopped {
            self.factor = (self.factor / 1.5).max(MIN_LR_FACTOR);
        } else if last_kl < self.target_kl / 2.0 {
            self.factor = (self.factor * 1.5).min(1.0);
        }
    }
}
