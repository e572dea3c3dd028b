//! The robot's surfaces in the environment (`[contact]`): the collision
//! pairs as the roles define them (the base side is the root body and the
//! wheels, the arm everything else, the home pose `reset.home_joints`; the
//! client's body, `[client]`, its own side), and what a physics step's
//! distances say.

use super::shield::Shield;
use super::Roles;
use crate::collision::{CollisionSet, DistanceScratch, PairGroup, Side};
use crate::config::{ContactRule, ContactSection};
use crate::dynamics::{forward_kinematics, Data};
use crate::model::{Collider, Model};
use crate::spatial::Se3;

/// The collision set of `model` with these roles, the pairs that touch at
/// the home joint angles (`home`, [rad], arm order) left out, and the
/// client's colliders (its frame's) if it has a body.
pub fn collision_set(
    model: &Model,
    roles: &Roles,
    home: &[f64],
    client: &[Collider],
) -> CollisionSet {
    let mut base_side = vec![false; model.bodies.len()];
    base_side[0] = true;
    for &joint in &roles.joints[..roles.wheels] {
        base_side[joint + 1] = true;
    }
    let mut q = model.neutral();
    for (&joint, &angle) in roles.arm().iter().zip(home) {
        q[model.bodies[joint + 1].idx_q] = angle;
    }
    let mut data = Data::new(model);
    forward_kinematics(model, &mut data, q.as_slice());
    CollisionSet::new(model, &base_side, client, &data.o_m_i)
}

/// What the distances of one or more physics steps say.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Contact {
    /// The smallest signed distance [m] of each pair group
    /// ([`PairGroup::ALL`] order): at least `contact.cutoff` where no pair is
    /// closer than that; infinite for a group without pairs, and everywhere
    /// when contact is not checked.
    pub smallest: [f64; 3],
    /// The deepest penetration [m]; 0: none.
    pub depth: f64,
    /// The pair of the deepest penetration (collider indices of the
    /// environment's [`CollisionSet`]) and its group.
    pub pair: Option<(u16, u16, PairGroup)>,
}

impl Contact {
    /// Nothing checked, nothing touching.
    pub const NONE: Contact = Contact {
        smallest: [f64::INFINITY; 3],
        depth: 0.0,
        pair: None,
    };

    /// Whether anything penetrates.
    pub fn touching(&self) -> bool {
        self.depth > 0.0
    }

    /// This and `other` as one: the smaller distances, the deeper penetration.
    pub fn merge(&mut self, other: &Contact) {
        for (a, b) in self.smallest.iter_mut().zip(other.smallest) {
            *a = a.min(b);
        }
        if other.depth > self.depth {
            self.depth = other.depth;
            self.pair = other.pair;
        }
    }
}

/// Which pairs [`ContactCheck::touching`] asks about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pairs {
    /// The robot's own (`arm_base`, `arm_self`).
    Robot,
    /// Every checked pair.
    All,
    /// The client against the robot's base side (the bus and the wheels).
    ClientBase,
}

/// One environment's contact check: the pairs and their buffers.
#[derive(Debug)]
pub struct ContactCheck {
    set: CollisionSet,
    scratch: DistanceScratch,
    /// Kinematics of the configurations the reset checks.
    data: Data,
    cutoff: f64,
    /// Whether a penetration ends the episode.
    pub ends: bool,
    /// Reward paid per physics step in contact.
    pub penalty: f64,
    /// The safety layer's distance barriers (`contact.shield`): margin [m]
    /// and gain [1/s]; `None`: off.
    pub keep: Option<(f64, f64)>,
    /// One distance gradient (over the generalized velocity).
    row: Vec<f64>,
    /// Whether `scratch` holds the distances of the current state: the
    /// last [`ContactCheck::check`] measured it and nothing has moved since
    /// (the environment checks after every step and every change of state),
    /// so the safety layer's next step reads them instead of measuring
    /// again.
    fresh: bool,
    /// Whether the client is held (`[grasp]`): its pairs are still checked
    /// but get no barrier, the client then moving with the commands.
    held: bool,
}

impl ContactCheck {
    /// The check `config` asks for, or `None` (off, or a robot without
    /// collision geometry: said once per process on stderr); `client` the
    /// client's colliders (its frame's; empty: no body).
    pub fn new(
        config: &ContactSection,
        model: &Model,
        roles: &Roles,
        home: &[f64],
        client: &[Collider],
    ) -> Option<Self> {
        if !config.check {
            return None;
        }
        if model.colliders.is_empty() {
            static SAID: std::sync::Once = std::sync::Once::new();
            SAID.call_once(|| {
                eprintln!(
                    "warning: robot '{}' has no <collision> geometry: contact is not checked",
                    model.name
                )
            });
            return None;
        }
        let set = collision_set(model, roles, home, client);
        Some(ContactCheck {
            scratch: set.scratch(),
            data: Data::new(model),
            set,
            cutoff: config.cutoff,
            ends: config.on_contact == ContactRule::End,
            penalty: config.penalty,
            keep: config.shield.then_some((config.margin, config.shield_gain)),
            row: vec![0.0; model.nv],
            fresh: false,
            held: false,
        })
    }

    /// The pairs checked.
    pub fn set(&self) -> &CollisionSet {
        &self.set
    }

    /// Whether any of the pairs `which` names penetrates with `model` at
    /// configuration `q`, the client's frame at `client` (GJK alone: no EPA,
    /// no allocation).
    pub fn touching(&mut self, model: &Model, q: &[f64], client: &Se3, which: Pairs) -> bool {
        forward_kinematics(model, &mut self.data, q);
        self.fresh = false;
        let set = &self.set;
        set.touching(
            &self.data.o_m_i,
            client,
            &mut self.scratch,
            |p| match which {
                Pairs::Robot => p.group != PairGroup::Client,
                Pairs::All => true,
                Pairs::ClientBase => p.group == PairGroup::Client && set.side(p.a) == Side::Base,
            },
        )
    }

    /// Adds to `shield` a distance barrier for every pair closer than the
    /// cutoff at the placements of `data` (after forward kinematics, with
    /// `model`), the client's frame at `client` moving with the twist
    /// `client_twist` (linear velocity [m/s] of its point `client_point`
    /// [m], angular velocity [rad/s]; world). After [`Shield::prepare`].
    /// The distances are those [`ContactCheck::check`] measured last: the
    /// environment checks every state it moves to, so they are the
    /// current state's.
    pub fn keep_distances(
        &mut self,
        model: &Model,
        data: &Data,
        client: &Se3,
        client_twist: (
            &nalgebra::Vector3<f64>,
            &nalgebra::Vector3<f64>,
            &nalgebra::Vector3<f64>,
        ),
        joints: &[usize],
        shield: &mut Shield,
    ) {
        let Some((margin, gain)) = self.keep else {
            return;
        };
        if !self.fresh {
            self.set
                .distances(&data.o_m_i, client, self.cutoff, &mut self.scratch);
        }
        // The step about to be taken moves the state.
        self.fresh = false;
        let (point, velocity, spin) = client_twist;
        for (k, pair) in self.set.pairs().iter().enumerate() {
            let d = self.scratch.pairs[k];
            if !d.exact
                || d.distance >= self.cutoff
                || (self.held && pair.group == PairGroup::Client)
            {
                continue;
            }
            self.set
                .distance_gradient(model, data, k, &d, &mut self.row);
            let extra = if pair.group == PairGroup::Client {
                d.normal.dot(&(velocity + spin.cross(&(d.point_b - point))))
            } else {
                0.0
            };
            // A pair that rests closer than the margin in the home pose (a
            // housing by the next link) keeps half its home distance.
            let keep = margin.min(0.5 * self.set.home_distance(k));
            shield.keep_distance(model, joints, &self.row, extra, d.distance, keep, gain);
        }
    }

    /// Whether the client is held (its pairs then get no barrier).
    pub fn hold_client(&mut self, held: bool) {
        self.held = held;
    }

    /// The number of pairs (the most distance barriers a step adds).
    pub fn pair_count(&self) -> usize {
        self.set.pairs().len()
    }

    /// The distances at the placements of `data` (after forward kinematics),
    /// the client's frame at `client`.
    pub fn check(&mut self, data: &Data, client: &Se3) -> Contact {
        self.set
            .distances(&data.o_m_i, client, self.cutoff, &mut self.scratch);
        self.fresh = true;
        let mut c = Contact {
            smallest: self.set.smallest(&self.scratch),
            ..Contact::NONE
        };
        for (pair, d) in self.set.pairs().iter().zip(&self.scratch.pairs) {
            if -d.distance > c.depth {
                c.depth = -d.distance;
                c.pair = Some((pair.a as u16, pair.b as u16, pair.group));
            }
        }
        c
    }
}
