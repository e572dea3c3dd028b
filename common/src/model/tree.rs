//! The URDF's links and joints as a tree, checked joint by joint, and the
//! bodies made from it: fixed links merged into their movable parent, their
//! inertias summed, the masses checked.

use super::*;

/// A URDF's links and joints as a tree: every joint's type and references
/// checked, each link's parent joint.
pub(super) struct Tree<'a> {
    robot: &'a urdf_rs::Robot,
    lines: &'a Lines,
    link_index: HashMap<&'a str, usize>,
    /// The joint whose child each link is (none: the root).
    parent_joint: Vec<Option<usize>>,
}

impl<'a> Tree<'a> {
    /// Checks each joint (a supported type, finite origin and axis, links that
    /// exist, one parent per link) and records the parents.
    pub(super) fn of(robot: &'a urdf_rs::Robot, lines: &'a Lines) -> Result<Tree<'a>, ModelError> {
        use urdf_rs::JointType;
        let link_index: HashMap<&str, usize> = robot
            .links
            .iter()
            .enumerate()
            .map(|(i, l)| (l.name.as_str(), i))
            .collect();
        let mut parent_joint: Vec<Option<usize>> = vec![None; robot.links.len()];
        for (ji, j) in robot.joints.iter().enumerate() {
            let line = lines.joint(&j.name);
            match j.joint_type {
                JointType::Revolute | JointType::Continuous | JointType::Fixed => {}
                ref other => {
                    return Err(ModelError::UnsupportedJointType {
                        joint: j.name.clone(),
                        kind: format!("{other:?}").to_lowercase(),
                        line,
                    })
                }
            }
            if !all_finite(&j.origin) || !j.axis.xyz.iter().all(|x| x.is_finite()) {
                return Err(ModelError::NonFinite {
                    element: "joint",
                    name: j.name.clone(),
                    field: "origin or axis",
                    line,
                });
            }
            for name in [&j.parent.link, &j.child.link] {
                if !link_index.contains_key(name.as_str()) {
                    return Err(ModelError::UnknownLink {
                        joint: j.name.clone(),
                        link: name.clone(),
                        line,
                    });
                }
            }
            let child = link_index[j.child.link.as_str()];
            if let Some(first) = parent_joint[child] {
                return Err(ModelError::MultipleParents {
                    link: j.child.link.clone(),
                    first: robot.joints[first].name.clone(),
                    second: j.name.clone(),
                    line,
                });
            }
            parent_joint[child] = Some(ji);
        }
        Ok(Tree {
            robot,
            lines,
            link_index,
            parent_joint,
        })
    }

    /// The one link without a parent joint.
    pub(super) fn root(&self) -> Result<usize, ModelError> {
        let roots: Vec<usize> = (0..self.robot.links.len())
            .filter(|&l| self.parent_joint[l].is_none())
            .collect();
        match roots.as_slice() {
            [] => Err(ModelError::NoRoot),
            [r] => Ok(*r),
            many => Err(ModelError::MultipleRoots {
                links: many
                    .iter()
                    .map(|&l| self.robot.links[l].name.clone())
                    .collect(),
            }),
        }
    }

    /// The parent link of link `l` (not the root).
    pub(super) fn parent_link(&self, l: usize) -> usize {
        let j = &self.robot.joints[self.parent_joint[l].expect("non-root links have a parent")];
        self.link_index[j.parent.link.as_str()]
    }

    /// For every link, the link of the movable body it is fixed to and its
    /// placement in that body. Every link must reach the root through its
    /// parents, else it is on a loop.
    pub(super) fn anchors(&self, root: usize) -> Result<Vec<(usize, Se3)>, ModelError> {
        let links = &self.robot.links;
        let mut anchor: Vec<Option<(usize, Se3)>> = vec![None; links.len()];
        anchor[root] = Some((root, Se3::identity()));
        for start in 0..links.len() {
            let mut chain = Vec::new();
            let mut l = start;
            while anchor[l].is_none() {
                if chain.contains(&l) || chain.len() > links.len() {
                    return Err(ModelError::Loop {
                        link: links[l].name.clone(),
                        line: self.lines.link(&links[l].name),
                    });
                }
                chain.push(l);
                l = self.parent_link(l);
            }
            for &c in chain.iter().rev() {
                let j = &self.robot.joints[self.parent_joint[c].expect("non-root")];
                let a = if j.joint_type == urdf_rs::JointType::Fixed {
                    let (body, m) = anchor[self.parent_link(c)].expect("set above");
                    (body, m.compose(&pose(&j.origin)))
                } else {
                    (c, Se3::identity())
                };
                anchor[c] = Some(a);
            }
        }
        Ok(anchor
            .into_iter()
            .map(|a| a.expect("all reached"))
            .collect())
    }

    /// The bodies: the free-floating root, then one per movable joint in file
    /// order, each emitted once its parent body is (topological order, ties by
    /// file order); and which body each anchoring link became.
    pub(super) fn bodies(
        &self,
        root: usize,
        anchor: &[(usize, Se3)],
    ) -> Result<(Vec<Body>, HashMap<usize, usize>), ModelError> {
        let robot = self.robot;
        let movable: Vec<usize> = (0..robot.joints.len())
            .filter(|&j| robot.joints[j].joint_type != urdf_rs::JointType::Fixed)
            .collect();
        let mut body_of_link: HashMap<usize, usize> = HashMap::from([(root, 0)]);
        let mut bodies = vec![Body {
            name: robot.links[root].name.clone(),
            joint_name: String::new(),
            parent: None,
            placement: Se3::identity(),
            kind: JointKind::Free,
            axis_kind: AxisKind::General,
            placement_rot_identity: true,
            idx_q: 0,
            idx_v: 0,
            limits: JointLimits {
                lower: f64::NEG_INFINITY,
                upper: f64::INFINITY,
                velocity: f64::INFINITY,
                effort: f64::INFINITY,
            },
            inertia: Inertia::zero(),
            principal: PrincipalInertia::new(&Matrix3::zeros()),
        }];
        let mut done = vec![false; movable.len()];
        while bodies.len() <= movable.len() {
            let next = (0..movable.len()).find(|&k| {
                !done[k] && {
                    let j = &robot.joints[movable[k]];
                    body_of_link.contains_key(&anchor[self.link_index[j.parent.link.as_str()]].0)
                }
            });
            let k = next.expect("every movable joint's parent is reachable from the root");
            done[k] = true;
            let j = &robot.joints[movable[k]];
            let line = self.lines.joint(&j.name);
            let (plink, pm) = anchor[self.link_index[j.parent.link.as_str()]];
            let axis = Vector3::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]);
            if axis.norm() < 1e-12 {
                return Err(ModelError::ZeroAxis {
                    joint: j.name.clone(),
                    line,
                });
            }
            let n = bodies.len() - 1;
            let child = self.link_index[j.child.link.as_str()];
            body_of_link.insert(child, bodies.len());
            let placement = pm.compose(&pose(&j.origin));
            let axis = axis.normalize();
            bodies.push(Body {
                name: j.child.link.clone(),
                joint_name: j.name.clone(),
                parent: Some(body_of_link[&plink]),
                placement,
                kind: JointKind::Revolute { axis },
                axis_kind: AxisKind::of(&axis),
                placement_rot_identity: placement.rot == Matrix3::identity(),
                idx_q: BASE_NQ + n,
                idx_v: BASE_NV + n,
                limits: joint_limits(j, line)?,
                inertia: Inertia::zero(),
                principal: PrincipalInertia::new(&Matrix3::zeros()),
            });
        }
        Ok((bodies, body_of_link))
    }
}

/// Merges every link's inertia into its body (and each body's principal
/// axes); returns one frame per link.
pub(super) fn merge_links(
    robot: &urdf_rs::Robot,
    anchor: &[(usize, Se3)],
    inertias: &[Inertia],
    body_of_link: &HashMap<usize, usize>,
    bodies: &mut [Body],
) -> Vec<Frame> {
    let mut frames = Vec::with_capacity(robot.links.len());
    for (l, link) in robot.links.iter().enumerate() {
        let (blink, m) = anchor[l];
        frames.push(Frame {
            name: link.name.clone(),
            body: body_of_link[&blink],
            placement: m,
            inertia: inertias[l],
        });
    }
    merge_inertias(&frames, bodies, |_| BodyScale::ONE);
    frames
}

/// Each body's inertia as the sum of its links' (`frames`, in link order),
/// each link's mass and rotational inertia times its body's factors, and the
/// principal axes of the sum. With every factor 1 the sum is the one the URDF
/// gives, bit for bit. Allocates nothing.
pub(super) fn merge_inertias(
    frames: &[Frame],
    bodies: &mut [Body],
    scale: impl Fn(usize) -> BodyScale,
) {
    for b in bodies.iter_mut() {
        b.inertia = Inertia::zero();
    }
    for f in frames {
        let s = scale(f.body);
        let link = Inertia {
            mass: f.inertia.mass * s.mass,
            com: f.inertia.com,
            rot_inertia: f.inertia.rot_inertia * s.inertia,
        };
        let b = &mut bodies[f.body];
        b.inertia = b.inertia.add(&f.placement.act_inertia(&link));
    }
    for b in bodies.iter_mut() {
        b.principal = PrincipalInertia::new(&b.inertia.rot_inertia);
    }
}

/// Every body needs a positive mass and a positive definite inertia.
pub(super) fn check_masses(bodies: &[Body]) -> Result<(), ModelError> {
    for b in bodies {
        let eig = SymmetricEigen::new(b.inertia.rot_inertia).eigenvalues;
        if b.inertia.mass <= 0.0 || eig.iter().any(|&e| e <= 0.0) {
            return Err(ModelError::MasslessBody {
                link: b.name.clone(),
            });
        }
    }
    Ok(())
}
