//! The sections of the run config about bodies and their surfaces:
//! `[contact]` (the robot's collision pairs) and `[client]` (the body the
//! target fixture is on).

use super::rules::*;
use super::section::section;
use super::ConfigError;
use serde::{Deserialize, Serialize};

/// What a penetration does to the episode (`contact.on_contact`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ContactRule {
    /// The episode ends, terminated without success.
    End,
    /// The episode goes on (it pays `contact.penalty` for each physics step
    /// in contact): contact is reported, the motion is not changed.
    Continue,
}

section! {
    /// `[contact]`: the robot's surfaces (the URDF's `<collision>`
    /// geometry). After every physics step, every pair that can touch
    /// (docs/CONTACT.md) gets its signed distance: arm against the base's
    /// bus and wheels (`arm_base`), arm against itself (`arm_self`). Off by
    /// default: nothing is computed and the run is the one without it.
    "contact" ContactSection / ContactPatch {
        /// Check the distances after every physics step.
        check: bool = false, "-", BOOL;
        /// `"end"`: a penetration ends the episode (terminated, not a
        /// success); `"continue"`: it is reported and the episode goes on.
        on_contact: ContactRule = ContactRule::End, "-", Any("\"end\" or \"continue\"");
        /// Reward paid for each physics step with a penetration (subtracted;
        /// with `"end"` once, at the step that ends the episode).
        penalty: f64 = 0.0, "reward", NonNegative;
        /// Pairs whose bounding spheres are farther apart than this get no
        /// exact distance (their distance is reported as at least this):
        /// the broad phase.
        cutoff: f64 = 0.1, "m", Positive;
        /// The safety layer keeps every checked pair closer than `cutoff`
        /// at least `margin` apart: a barrier on each one's distance,
        /// `ḋ >= -shield_gain (d - margin)`, through its closest points'
        /// Jacobians over every commanded rate (the base's motion from
        /// momentum conservation), solved together with the base-attitude
        /// barrier (`action.base_shield`) where that is on. Needs `check`.
        shield: bool = false, "-", BOOL;
        /// The distance the safety layer keeps.
        margin: f64 = 0.02, "m", NonNegative;
        /// How fast a distance may close toward `margin`.
        shield_gain: f64 = 5.0, "1/s", Positive;
    }
}

section! {
    /// `[client]`: the body the target fixture is on (a satellite to
    /// service). Its frame: origin at the bus's centre, z along the
    /// fixture's approach axis (the tool's x at the target), x along the
    /// tool's y at the target. The fixture sits `standoff` in front of the
    /// centre of the bus's -z face, so the tool reaches it without touching
    /// the bus; the client moves with `[target]`'s drift and tumble (the
    /// spin axis through the bus's centre, so `target.spin_radius` must be
    /// 0: the body sets the fixture's lever). All sizes 0: no body (the
    /// fixture alone, as before).
    "client" ClientSection / ClientPatch {
        /// The bus's edge lengths along the client's x, y, z (all 0: no
        /// body; else all > 0).
        size: [f64; 3] = [0.0, 0.0, 0.0], "m", NonNegative;
        /// The fixture's distance in front of the bus's -z face.
        standoff: f64 = 0.1, "m", NonNegative;
        /// Two solar panels along the client's y axis, tip to tip (0: none;
        /// else more than `size[1]`): thin boxes from the bus's sides.
        panel_span: f64 = 0.0, "m", NonNegative;
        /// Each panel's width (along the client's x).
        panel_width: f64 = 0.5, "m", Positive;
        /// Each panel's thickness (along the client's z).
        panel_thickness: f64 = 0.02, "m", Positive;
        /// The client's mass: what `[grasp]` joins to the tool (before the
        /// grasp the client's motion is prescribed by `[target]`). Its
        /// centre of mass is the bus's centre.
        mass: f64 = 0.0, "kg", NonNegative;
        /// Its principal moments of inertia about its centre, client axes
        /// (used as `mass` is).
        inertia: [f64; 3] = [0.0, 0.0, 0.0], "kg m^2", NonNegative;
    }
}

impl ClientSection {
    /// Whether the client has a body.
    pub fn has_body(&self) -> bool {
        self.size.iter().any(|&x| x > 0.0)
    }
}

section! {
    /// `[grasp]`: the capture as a physical event. When the tool reaches the
    /// fixture (within `position`), the gripper closes by itself, as a
    /// latching capture mechanism does: inside the rest of the envelope
    /// (`orientation`, `speed`, `spin`) the client is joined rigidly to the
    /// tool (a perfectly plastic impulse, the joints passive during it) and
    /// the episode goes on with the stack; outside it the capture fails
    /// with its reason and the episode ends. Success is then the stack
    /// brought to rest and pointed: every body but the wheels turning slower
    /// than `rest_rate`, the base within `task.success_base`, for
    /// `rest_time`, touching nothing, no joint at its effort limit (from the
    /// first command after the grasp) and no wheel at its speed limit.
    /// Needs a client body with a mass (`client.size`, `client.mass`,
    /// `client.inertia`).
    "grasp" GraspSection / GraspPatch {
        /// Join the client to the tool when the tool reaches the fixture.
        enabled: bool = false, "-", BOOL;
        /// The tool's distance from the fixture at which the gripper closes.
        position: f64 = 0.02, "m", NonNegative;
        /// The largest tool orientation error to the fixture at closing.
        orientation: f64 = 0.05, "rad", NonNegative;
        /// The largest speed of the tool's point relative to the fixture's
        /// at closing.
        speed: f64 = 0.05, "m/s", NonNegative;
        /// The largest angular speed of the tool relative to the client at
        /// closing.
        spin: f64 = 0.05, "rad/s", NonNegative;
        /// At rest: every body but the wheels turns slower than this.
        rest_rate: f64 = 0.1, "deg/s", Positive;
        /// How long the stack stays at rest and pointed for a success.
        rest_time: f64 = 2.0, "s", Positive;
        /// The client's mass and moments of inertia are each drawn per
        /// episode as `client.mass` (`client.inertia`) times a factor
        /// uniform in [1 - x, 1 + x]; the controllers (the policy's
        /// observation, the safety layer, the baseline) know only the
        /// nominal client.
        mass_spread: f64 = 0.0, "-", Interval::FRACTION;
        /// The client's true mass and moments are also this times nominal
        /// (before the spread's factor), unknown to the controllers as the
        /// spread is: a mass error for sweeps (`learner sweep --key
        /// grasp.mass_scale`).
        mass_scale: f64 = 1.0, "-", Positive;
        /// How much of the episode the reach check follows the fixture for
        /// (`reset.reachable_targets`; at most `task.max_steps`): once
        /// held, the fixture no longer moves on its own.
        approach_time: f64 = 10.0, "s", Positive;
        /// Reward paid once, at the grasp.
        bonus: f64 = 0.0, "reward", NonNegative;
        /// After the grasp, reward per physics step `-rate_weight * w`, `w`
        /// the fastest body's angular rate (the wheels excepted) [rad/s].
        rate_weight: f64 = 0.0, "reward s/rad", NonNegative;
    }
}
