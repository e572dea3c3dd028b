//! Distances between the robot's surfaces, and between the robot and a
//! client body: which pairs of colliders are checked, their signed
//! distances and closest points every command, and the gradient of a
//! distance over the generalized velocity.
//!
//! Owns [`CollisionSet`] (the colliders as parry shapes, the pairs that can
//! touch with their [`PairGroup`], the pairs left out and why) and
//! [`DistanceScratch`] (the per-pair results, reused each call). Pairs are
//! chosen the way an SRDF does for MoveIt: two colliders on the same body,
//! on adjacent bodies (one the other's parent), or touching in the home pose
//! are never checked; base-side colliders (the root body and the wheels) are
//! not checked against each other. A broad phase of bounding spheres skips
//! the narrow phase of every pair farther apart than the query's cutoff.
//!
//! Narrow phase: parry's GJK between each shape's convex core (a box, a
//! cylinder, a segment or a point), then the core's rounding radius (a
//! capsule's or a sphere's) subtracted, so spheres and capsules are exact;
//! EPA (one reused instance) where the cores overlap. Signed distances in m:
//! negative is penetration depth. Points and normals in the world frame.

use crate::dynamics::Data;
use crate::model::{Collider, Model, Shape, BASE_NV};
use crate::spatial::Se3;
use nalgebra::{Matrix3, Vector3};
use parry3d_f64::math::{Matrix as PMat3, Pose, Rotation, Vector};
use parry3d_f64::query::epa::EPA;
use parry3d_f64::query::gjk::{self, CsoPoint, GJKResult, VoronoiSimplex};
use parry3d_f64::shape::{Ball, ConvexPolyhedron, Cuboid, Cylinder, Segment, SupportMap};

/// What a checked pair is between.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum PairGroup {
    /// An arm collider against the base's (the bus, the wheels).
    ArmBase,
    /// Two arm colliders on bodies that are not adjacent.
    ArmSelf,
    /// A robot collider against the client's.
    Client,
}

impl PairGroup {
    /// Every group, in report order.
    pub const ALL: [PairGroup; 3] = [PairGroup::ArmBase, PairGroup::ArmSelf, PairGroup::Client];

    /// The group's name in reports, metrics and configs.
    pub fn name(self) -> &'static str {
        match self {
            PairGroup::ArmBase => "arm_base",
            PairGroup::ArmSelf => "arm_self",
            PairGroup::Client => "client",
        }
    }
}

/// Which part of the scene a collider belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    /// The root body and the wheels.
    Base,
    /// Every other robot body.
    Arm,
    /// The client (its pose given per query).
    Client,
}

/// Where a collider is fixed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Attach {
    /// On a body of the robot's model.
    Robot(usize),
    /// On the client.
    Client,
}

/// A shape's convex core; the shape is the core dilated by a radius.
#[derive(Clone, Debug)]
enum Core {
    Cuboid(Cuboid),
    Cylinder(Cylinder),
    Segment(Segment),
    Point(Ball),
    Convex(ConvexPolyhedron),
}

impl Core {
    fn support(&self) -> &dyn SupportMap {
        match self {
            Core::Cuboid(s) => s,
            Core::Cylinder(s) => s,
            Core::Segment(s) => s,
            Core::Point(s) => s,
            Core::Convex(s) => s,
        }
    }
}

/// One collider as the narrow phase sees it.
#[derive(Clone, Debug)]
struct Part {
    name: String,
    shape: Shape,
    attach: Attach,
    side: Side,
    /// The core's frame in the attachment's frame (parry's cylinder runs
    /// along y, URDF's along z: its frame is turned about x).
    placement: Se3,
    core: Core,
    /// The rounding radius [m] (0 but for spheres and capsules).
    radius: f64,
    /// The bounding sphere's radius about `placement`'s origin [m].
    bound: f64,
}

/// A pair that is checked.
#[derive(Clone, Debug, PartialEq)]
pub struct Pair {
    /// Index of the first collider (the one on the arm, or the robot's for
    /// a client pair).
    pub a: usize,
    /// Index of the second.
    pub b: usize,
    /// What the pair is between.
    pub group: PairGroup,
}

/// Why a pair of colliders that could touch is not checked.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Exclusion {
    /// Both on one body.
    SameBody,
    /// On a body and its parent: the joint keeps them together.
    Adjacent,
    /// Touching (distance <= [`HOME_CONTACT`]) in the home pose.
    TouchingAtHome,
}

/// Pairs closer than this in the home pose [m] are taken to touch by design
/// (a link's housing on the next one's) and are not checked.
pub const HOME_CONTACT: f64 = 1e-3;

/// Deep overlaps per pair of the set's distinct shapes that
/// [`CollisionSet::scratch`] runs EPA on, to grow its buffers before the
/// queries.
const WARM_UP: usize = 24;

/// The signed distance of one pair, world frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairDistance {
    /// Signed distance [m] (< 0: penetration depth). Where `exact` is false
    /// the pair was farther than the cutoff and this is a lower bound.
    pub distance: f64,
    /// Whether `distance` and the points are the narrow phase's.
    pub exact: bool,
    /// Closest point on the first collider [m, world].
    pub point_a: Vector3<f64>,
    /// Closest point on the second [m, world].
    pub point_b: Vector3<f64>,
    /// Unit normal from the first collider to the second (world).
    pub normal: Vector3<f64>,
}

impl PairDistance {
    const FAR: PairDistance = PairDistance {
        distance: f64::INFINITY,
        exact: false,
        point_a: Vector3::new(0.0, 0.0, 0.0),
        point_b: Vector3::new(0.0, 0.0, 0.0),
        normal: Vector3::new(0.0, 0.0, 0.0),
    };
}

/// The colliders of a robot (and of its client), and the pairs checked.
#[derive(Clone, Debug)]
pub struct CollisionSet {
    parts: Vec<Part>,
    pairs: Vec<Pair>,
    /// Each pair's distance in the home pose [m] (infinite for client pairs).
    home: Vec<f64>,
    excluded: Vec<(usize, usize, Exclusion)>,
}

/// Per-call buffers: one result per pair, GJK's simplex, EPA's polytope.
/// Made once per set; a query allocates nothing (EPA only grows while its
/// largest polytope so far grows).
pub struct DistanceScratch {
    /// One per pair of the set, in [`CollisionSet::pairs`] order.
    pub pairs: Vec<PairDistance>,
    world: Vec<Se3>,
    simplex: VoronoiSimplex,
    epa: EPA,
}

impl std::fmt::Debug for DistanceScratch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DistanceScratch")
            .field("pairs", &self.pairs)
            .finish_non_exhaustive()
    }
}

fn to_parry_vector(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x, v.y, v.z)
}

fn from_parry_vector(v: Vector) -> Vector3<f64> {
    Vector3::new(v.x, v.y, v.z)
}

fn to_parry_pose(m: &Se3) -> Pose {
    let r = &m.rot;
    let cols = PMat3::from_cols(
        Vector::new(r[(0, 0)], r[(1, 0)], r[(2, 0)]),
        Vector::new(r[(0, 1)], r[(1, 1)], r[(2, 1)]),
        Vector::new(r[(0, 2)], r[(1, 2)], r[(2, 2)]),
    );
    Pose::from_parts(
        to_parry_vector(&m.trans),
        Rotation::from_mat3(&cols).normalize(),
    )
}

/// The convex core, its frame in the shape's frame, and the rounding radius.
fn core_of(shape: &Shape) -> (Core, Matrix3<f64>, f64) {
    let turn_y_to_z = Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0);
    match *shape {
        Shape::Convex { ref points } => {
            let points: Vec<Vector> = points.iter().map(to_parry_vector).collect();
            let hull = ConvexPolyhedron::from_convex_hull(&points)
                .expect("a model's convex shape is the hull of its own vertices");
            (Core::Convex(hull), Matrix3::identity(), 0.0)
        }
        Shape::Box { size } => (
            Core::Cuboid(Cuboid::new(to_parry_vector(&(size * 0.5)))),
            Matrix3::identity(),
            0.0,
        ),
        Shape::Cylinder { radius, length } => (
            Core::Cylinder(Cylinder::new(0.5 * length, radius)),
            turn_y_to_z,
            0.0,
        ),
        Shape::Capsule { radius, length } => (
            Core::Segment(Segment::new(
                Vector::new(0.0, 0.0, -0.5 * length),
                Vector::new(0.0, 0.0, 0.5 * length),
            )),
            Matrix3::identity(),
            radius,
        ),
        Shape::Sphere { radius } => (Core::Point(Ball::new(0.0)), Matrix3::identity(), radius),
    }
}

impl Part {
    fn new(c: &Collider, attach: Attach, side: Side) -> Part {
        let (core, turn, radius) = core_of(&c.shape);
        Part {
            name: c.name(),
            shape: c.shape.clone(),
            attach,
            side,
            placement: c.placement.compose(&Se3::new(turn, Vector3::zeros())),
            core,
            radius,
            bound: c.shape.bounding_radius(),
        }
    }
}

/// Core distances below this [m] are checked with EPA for an overlap.
const TOUCH: f64 = 1e-9;

/// EPA's closest points of two overlapping cores, GJK restarted from the
/// coordinate axes until its simplex holds the origin (a touch-like stop
/// leaves a simplex EPA cannot start from).
fn overlap(
    pos12: &Pose,
    g1: &dyn SupportMap,
    g2: &dyn SupportMap,
    simplex: &mut VoronoiSimplex,
    epa: &mut EPA,
) -> Option<(Vector, Vector, Vector)> {
    for dir in [
        Vector::X,
        Vector::Y,
        Vector::Z,
        -Vector::X,
        -Vector::Y,
        -Vector::Z,
    ] {
        simplex.reset(CsoPoint::from_shapes(pos12, g1, g2, dir));
        if gjk::closest_points(pos12, g1, g2, 0.0, true, simplex) == GJKResult::Intersection {
            if let Some(found) = epa.closest_points(pos12, g1, g2, simplex) {
                if (found.1 - found.0).dot(found.2) < -TOUCH {
                    return Some(found);
                }
            }
        }
    }
    None
}

/// The signed distance between two placed parts, or `None` when their cores
/// are farther apart than `max_core` [m].
fn narrow(
    a: &Part,
    wa: &Se3,
    b: &Part,
    wb: &Se3,
    max_core: f64,
    simplex: &mut VoronoiSimplex,
    epa: &mut EPA,
) -> Option<PairDistance> {
    let pos12 = to_parry_pose(&wa.inv_compose(wb));
    let (g1, g2) = (a.core.support(), b.core.support());
    let dir = pos12.translation.try_normalize().unwrap_or(Vector::X);
    simplex.reset(CsoPoint::from_shapes(&pos12, g1, g2, dir));
    let (mut p1, mut p2, mut n) = match gjk::closest_points(&pos12, g1, g2, max_core, true, simplex)
    {
        GJKResult::ClosestPoints(p1, p2, n) => (p1, p2, n),
        GJKResult::Intersection => epa.closest_points(&pos12, g1, g2, simplex).unwrap_or((
            Vector::ZERO,
            Vector::ZERO,
            Vector::X,
        )),
        GJKResult::NoIntersection(_) | GJKResult::Proximity(_) => return None,
    };
    // GJK takes some deep overlaps of curved cores for a touch, and EPA
    // can then stop at a face through the origin: restarted, they tell a
    // touch from an overlap.
    if (p2 - p1).dot(n).abs() < TOUCH {
        if let Some(found) = overlap(&pos12, g1, g2, simplex, epa) {
            (p1, p2, n) = found;
        }
    }
    let (p1, p2, n) = (
        from_parry_vector(p1),
        from_parry_vector(p2),
        from_parry_vector(n),
    );
    let core = (p2 - p1).dot(&n);
    let normal = wa.rot * n;
    Some(PairDistance {
        distance: core - a.radius - b.radius,
        exact: true,
        point_a: wa.act_point(&p1) + normal * a.radius,
        point_b: wa.act_point(&p2) - normal * b.radius,
        normal,
    })
}

impl CollisionSet {
    /// The robot's colliders (`model.colliders`) and the client's
    /// (`client`, placed in the client's frame), the pairs that can touch,
    /// those left out. `base_side[i]`: whether body `i` is on the base's side
    /// (the root and the wheels). `home` is the world placement of every body
    /// in the home pose.
    pub fn new(model: &Model, base_side: &[bool], client: &[Collider], home: &[Se3]) -> Self {
        let mut parts: Vec<Part> = model
            .colliders
            .iter()
            .map(|c| {
                let side = if base_side[c.body] {
                    Side::Base
                } else {
                    Side::Arm
                };
                Part::new(c, Attach::Robot(c.body), side)
            })
            .collect();
        parts.extend(
            client
                .iter()
                .map(|c| Part::new(c, Attach::Client, Side::Client)),
        );
        let mut set = CollisionSet {
            parts,
            pairs: Vec::new(),
            home: Vec::new(),
            excluded: Vec::new(),
        };
        let adjacent = |x: usize, y: usize| {
            model.bodies[x].parent == Some(y) || model.bodies[y].parent == Some(x)
        };
        let (mut simplex, mut epa) = (VoronoiSimplex::new(), EPA::new());
        for a in 0..set.parts.len() {
            for b in a + 1..set.parts.len() {
                let (pa, pb) = (&set.parts[a], &set.parts[b]);
                let group = match (pa.side, pb.side) {
                    (Side::Base, Side::Base) | (Side::Client, Side::Client) => continue,
                    (Side::Client, _) | (_, Side::Client) => PairGroup::Client,
                    (Side::Arm, Side::Arm) => PairGroup::ArmSelf,
                    _ => PairGroup::ArmBase,
                };
                // The arm's (or the robot's) collider first.
                let (a, b) = if pb.side == Side::Arm || pa.side == Side::Client {
                    (b, a)
                } else {
                    (a, b)
                };
                let (pa, pb) = (&set.parts[a], &set.parts[b]);
                let mut at_home = f64::INFINITY;
                if let (Attach::Robot(x), Attach::Robot(y)) = (pa.attach, pb.attach) {
                    let why = if x == y {
                        Some(Exclusion::SameBody)
                    } else if adjacent(x, y) {
                        Some(Exclusion::Adjacent)
                    } else {
                        let (wa, wb) = (
                            home[x].compose(&pa.placement),
                            home[y].compose(&pb.placement),
                        );
                        at_home = narrow(pa, &wa, pb, &wb, f64::INFINITY, &mut simplex, &mut epa)
                            .map_or(f64::INFINITY, |d| d.distance);
                        (at_home <= HOME_CONTACT).then_some(Exclusion::TouchingAtHome)
                    };
                    if let Some(why) = why {
                        set.excluded.push((a, b, why));
                        continue;
                    }
                }
                set.pairs.push(Pair { a, b, group });
                set.home.push(at_home);
            }
        }
        set
    }

    /// The checked pairs.
    pub fn pairs(&self) -> &[Pair] {
        &self.pairs
    }

    /// Pair `k`'s distance in the home pose [m] (infinite for a client pair).
    pub fn home_distance(&self, k: usize) -> f64 {
        self.home[k]
    }

    /// The pairs left out, with why.
    pub fn excluded(&self) -> &[(usize, usize, Exclusion)] {
        &self.excluded
    }

    /// Number of colliders (robot's, then client's).
    pub fn len(&self) -> usize {
        self.parts.len()
    }

    /// Whether there are no colliders at all.
    pub fn is_empty(&self) -> bool {
        self.parts.is_empty()
    }

    /// Collider `i`'s name (`<link>_<index>`, the client's as configured).
    pub fn name(&self, i: usize) -> &str {
        &self.parts[i].name
    }

    /// Collider `i`'s shape.
    pub fn shape(&self, i: usize) -> &Shape {
        &self.parts[i].shape
    }

    /// Every collider's world placement into `out.world`: the robot's
    /// bodies at `bodies`, the client's frame at `client`.
    fn place(&self, bodies: &[Se3], client: &Se3, out: &mut DistanceScratch) {
        for (w, p) in out.world.iter_mut().zip(&self.parts) {
            let frame = match p.attach {
                Attach::Robot(i) => &bodies[i],
                Attach::Client => client,
            };
            *w = frame.compose(&p.placement);
        }
    }

    /// Which side collider `i` is on.
    pub fn side(&self, i: usize) -> Side {
        self.parts[i].side
    }

    /// Where collider `i` is fixed.
    pub fn attach(&self, i: usize) -> Attach {
        self.parts[i].attach
    }

    /// Buffers for [`CollisionSet::distances`], EPA's grown beforehand so
    /// that the queries allocate nothing.
    pub fn scratch(&self) -> DistanceScratch {
        let mut scratch = DistanceScratch {
            pairs: vec![PairDistance::FAR; self.pairs.len()],
            world: vec![Se3::identity(); self.parts.len()],
            simplex: VoronoiSimplex::new(),
            epa: EPA::new(),
        };
        // EPA's buffers grow to the largest polytope a query has needed:
        // deep overlaps of every kind of core in the set against every
        // other, from many directions, grow them past what the queries
        // meet (the allocation test's batch steps), once per set.
        let ball = |r: f64| Part {
            core: Core::Point(Ball::new(r)),
            shape: Shape::Sphere { radius: r },
            radius: 0.0,
            ..self.parts[0].clone()
        };
        let mut kinds: Vec<Part> = Vec::new();
        if !self.parts.is_empty() {
            // Balls as cores: EPA never meets their boundary exactly and runs
            // all its iterations.
            kinds.push(ball(0.3));
            kinds.push(ball(0.05));
        }
        // Every distinct shape of the set (its size too: the polytopes
        // differ with the aspect).
        for p in &self.parts {
            if !kinds
                .iter()
                .any(|q| q.shape == p.shape && q.radius == p.radius)
            {
                kinds.push(p.clone());
            }
        }
        for (i, a) in kinds.iter().enumerate() {
            for b in &kinds[i..] {
                for k in 0..WARM_UP {
                    let t = k as f64 * 0.61;
                    let depth = [0.05, 0.2, 0.5][k % 3];
                    let offset = Vector3::new(t.sin(), (1.7 * t).cos(), (2.3 * t).sin())
                        * depth
                        * a.bound.min(b.bound);
                    let turn = Se3::new(crate::spatial::rpy(t, 0.5 * t, 1.3 * t), offset);
                    let (wa, wb) = (Se3::identity(), turn);
                    narrow(a, &wa, b, &wb, 1.0, &mut scratch.simplex, &mut scratch.epa);
                }
            }
        }
        scratch
    }

    /// Every checked pair's signed distance into `out.pairs`, the robot's
    /// bodies at `bodies` (world placements, `Data::o_m_i`) and the client's
    /// frame at `client` (ignored without client colliders). Pairs whose
    /// bounding spheres are more than `cutoff` [m] apart get the spheres'
    /// gap as a lower bound (`exact` false) and no narrow phase.
    pub fn distances(&self, bodies: &[Se3], client: &Se3, cutoff: f64, out: &mut DistanceScratch) {
        self.place(bodies, client, out);
        for (pair, slot) in self.pairs.iter().zip(out.pairs.iter_mut()) {
            let (a, b) = (&self.parts[pair.a], &self.parts[pair.b]);
            let (wa, wb) = (&out.world[pair.a], &out.world[pair.b]);
            let gap = (wb.trans - wa.trans).norm() - a.bound - b.bound;
            *slot = if gap > cutoff {
                PairDistance {
                    distance: gap,
                    ..PairDistance::FAR
                }
            } else {
                let max_core = cutoff + a.radius + b.radius;
                narrow(a, wa, b, wb, max_core, &mut out.simplex, &mut out.epa).unwrap_or(
                    // Cores beyond the cutoff: the bound is the cutoff.
                    PairDistance {
                        distance: gap.max(cutoff),
                        ..PairDistance::FAR
                    },
                )
            };
        }
    }

    /// Whether any checked pair that `only` takes penetrates (or touches
    /// within 1e-9 m), the robot's bodies at `bodies`, the client's frame at
    /// `client`: GJK alone, no EPA and no allocation.
    pub fn touching(
        &self,
        bodies: &[Se3],
        client: &Se3,
        out: &mut DistanceScratch,
        only: impl Fn(&Pair) -> bool,
    ) -> bool {
        self.place(bodies, client, out);
        self.pairs.iter().filter(|p| only(p)).any(|pair| {
            let (a, b) = (&self.parts[pair.a], &self.parts[pair.b]);
            let (wa, wb) = (&out.world[pair.a], &out.world[pair.b]);
            if (wb.trans - wa.trans).norm() > a.bound + b.bound {
                return false;
            }
            let pos12 = to_parry_pose(&wa.inv_compose(wb));
            let (g1, g2) = (a.core.support(), b.core.support());
            let dir = pos12.translation.try_normalize().unwrap_or(Vector::X);
            out.simplex
                .reset(CsoPoint::from_shapes(&pos12, g1, g2, dir));
            let reach = a.radius + b.radius;
            match gjk::closest_points(&pos12, g1, g2, reach, true, &mut out.simplex) {
                GJKResult::ClosestPoints(p1, p2, n) => (p2 - p1).dot(n) - reach < TOUCH,
                GJKResult::Intersection => true,
                GJKResult::NoIntersection(_) | GJKResult::Proximity(_) => false,
            }
        })
    }

    /// The smallest distance of each group (`PairGroup::ALL` order) from a
    /// [`CollisionSet::distances`] result; infinite for a group with no pair.
    pub fn smallest(&self, out: &DistanceScratch) -> [f64; 3] {
        let mut m = [f64::INFINITY; 3];
        for (pair, d) in self.pairs.iter().zip(&out.pairs) {
            let g = pair.group as usize;
            m[g] = m[g].min(d.distance);
        }
        m
    }

    /// The gradient of pair `k`'s distance over the generalized velocity:
    /// `row · v` is the distance's rate [m/s] with the client still. Needs
    /// `d` exact (the closest points) and `data` after forward kinematics
    /// at the same configuration. `row` has length `model.nv`.
    pub fn distance_gradient(
        &self,
        model: &Model,
        data: &Data,
        k: usize,
        d: &PairDistance,
        row: &mut [f64],
    ) {
        row.fill(0.0);
        let pair = &self.pairs[k];
        for (part, p, sign) in [(pair.a, &d.point_a, -1.0), (pair.b, &d.point_b, 1.0)] {
            if let Attach::Robot(body) = self.parts[part].attach {
                add_point_rate(model, data, body, p, &(d.normal * sign), row);
            }
        }
    }
}

/// `row += nᵀ J_p`, `J_p` the world-frame linear Jacobian of the point `p`
/// (world) moving with `body`.
fn add_point_rate(
    model: &Model,
    data: &Data,
    body: usize,
    p: &Vector3<f64>,
    n: &Vector3<f64>,
    row: &mut [f64],
) {
    let mut j = body;
    while let Some(parent) = model.bodies[j].parent {
        let s = &data.o_s[j];
        row[model.bodies[j].idx_v] += n.dot(&(s.lin + s.ang.cross(p)));
        j = parent;
    }
    // The base's twist is in its own frame: v_p = R (v + ω × (R^T (p - o))).
    let base = &data.o_m_i[0];
    let local_n = base.rot.transpose() * n;
    let local_p = base.rot.transpose() * (p - base.trans);
    for k in 0..3 {
        row[k] += local_n[k];
    }
    let arm = local_p.cross(&local_n);
    for k in 0..3 {
        row[3 + k] += arm[k];
    }
    debug_assert_eq!(BASE_NV, 6);
}
