//! The staging figure (like the paper's figure 3) and an animated GIF of an
//! evaluated episode: the robot drawn in 3D with plotters — the satellite as its
//! box, the three reaction wheels as discs in their planes, the arm as the chain
//! of joint origins from the mount to the tool frame — plus the target.
//!
//! Geometry comes from the robot's URDF (the satellite's `<box>`, the wheels'
//! `<cylinder>` radii) and the run config (wheel and arm joint names, tool frame);
//! poses from forward kinematics of recorded configurations. World frame, metres.

use crate::config::RunConfig;
use crate::dynamics::{forward_kinematics, frame_placement};
use crate::env::ClientBody;
use crate::model::JointKind;
use crate::spatial::Se3;
use crate::{Data, Model};
use anyhow::Context;
use nalgebra::Vector3;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// Where Debian's fonts-dejavu-core puts its sans-serif face.
const FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

/// Registers DejaVu Sans as plotters' "sans-serif" (once): the text of every
/// figure rfsr draws (this drawing, the learner's plots).
pub fn register_font() -> anyhow::Result<()> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        let bytes =
            std::fs::read(FONT).map_err(|e| format!("unable to read the font {FONT} since {e}"))?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| format!("unable to use the font {FONT}"))
    })
    .clone()
    .map_err(|e| anyhow::anyhow!(e))
}

/// What is drawn and where it comes from.
pub struct Staging {
    model: Model,
    data: Data,
    /// Satellite box edge lengths [m] (satellite frame).
    box_size: [f64; 3],
    /// (body, axis in its frame, disc radius [m]) per wheel.
    wheels: Vec<(usize, Vector3<f64>, f64)>,
    /// Bodies of the arm joints, mount to wrist.
    arm: Vec<usize>,
    /// Frame of the arm's mount, if the URDF names one (`base_link`).
    mount: Option<usize>,
    /// The tool frame.
    tool: usize,
    /// The client's boxes (`[client]`): each one's placement in the client's
    /// frame and half edge lengths [m]; empty without a body.
    client_boxes: Vec<(Se3, Vector3<f64>)>,
}

/// One drawn instant: the configuration and the target position [m, world].
#[derive(Clone, Debug)]
pub struct Frame {
    /// Step of the episode.
    pub step: u32,
    /// Configuration (see `State::q`).
    pub q: Vec<f64>,
    /// Target position.
    pub target: [f64; 3],
    /// Where a moving target's client body has its centre [m, world]
    /// (`[target]`): drawn as the handle from it to the fixture; `None` for
    /// a target at rest.
    pub client: Option<[f64; 3]>,
    /// The client body's frame (world), where it has a body (`[client]`):
    /// its bus and panels are drawn.
    pub client_frame: Option<Se3>,
    /// Whether the client is held (`[grasp]`): it is drawn in green, and
    /// the caption says so.
    pub held: bool,
}

/// A frame's caption: its step, and whether the client is held.
fn caption(frame: &Frame) -> String {
    if frame.held {
        format!("step {} (client held)", frame.step)
    } else {
        format!("step {}", frame.step)
    }
}

type Poly = Vec<(f64, f64, f64)>;

/// The 12 edges of a box with half edge lengths `h` [m] placed at `pose`.
fn box_edges(pose: &Se3, h: &Vector3<f64>) -> Vec<Poly> {
    let corner = |i: usize| {
        let s = Vector3::new(
            if i & 1 == 0 { -h.x } else { h.x },
            if i & 2 == 0 { -h.y } else { h.y },
            if i & 4 == 0 { -h.z } else { h.z },
        );
        pt(&pose.act_point(&s))
    };
    (0..8)
        .flat_map(|i| [1, 2, 4].map(move |bit| (i, i | bit)))
        .filter(|(i, j)| i != j)
        .map(|(i, j)| vec![corner(i), corner(j)])
        .collect()
}

fn pt(v: &Vector3<f64>) -> (f64, f64, f64) {
    (v.x, v.y, v.z)
}

impl Staging {
    /// Reads the geometry for `config`'s robot.
    pub fn new(config: &RunConfig) -> anyhow::Result<Staging> {
        let path = &config.physics.urdf;
        let model = Model::from_urdf_file(path)?;
        let robot = urdf_rs::read_file(path)
            .with_context(|| format!("unable to read {} for the staging figure", path.display()))?;
        Staging::from_robot(config, model, &robot)
    }

    /// As [`Staging::new`] with the robot already read (`model` is `robot`'s).
    pub fn from_robot(
        config: &RunConfig,
        model: Model,
        robot: &urdf_rs::Robot,
    ) -> anyhow::Result<Staging> {
        let visual = |link: &str| {
            robot
                .links
                .iter()
                .find(|l| l.name == link)
                .and_then(|l| l.visual.first())
                .map(|v| v.geometry.clone())
        };
        let root = &model.bodies[0].name;
        let box_size = match visual(root) {
            Some(urdf_rs::Geometry::Box { size }) => [size[0], size[1], size[2]],
            _ => anyhow::bail!("the root link {root} has no <box> visual to draw"),
        };
        let body_of = |joint: &str| {
            model
                .bodies
                .iter()
                .position(|b| b.joint_name == joint)
                .with_context(|| format!("no joint {joint} in the robot"))
        };
        let mut wheels = Vec::new();
        for j in &config.task.wheel_joints {
            let b = body_of(j)?;
            let axis = match model.bodies[b].kind {
                JointKind::Revolute { axis } => axis,
                JointKind::Free => anyhow::bail!("wheel joint {j} is not revolute"),
            };
            let radius = match visual(&model.bodies[b].name) {
                Some(urdf_rs::Geometry::Cylinder { radius, .. }) => radius,
                _ => 0.1,
            };
            wheels.push((b, axis, radius));
        }
        let arm = config
            .task
            .arm_joints
            .iter()
            .map(|j| body_of(j))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let tool = model
            .frame_id(&config.task.tool_frame)
            .with_context(|| format!("no frame {}", config.task.tool_frame))?;
        Ok(Staging {
            data: Data::new(&model),
            mount: model.frame_id("base_link"),
            model,
            box_size,
            wheels,
            arm,
            tool,
            client_boxes: ClientBody::new(&config.client)
                .map(|b| b.boxes().collect())
                .unwrap_or_default(),
        })
    }

    /// The polylines of the robot at configuration `q`: box edges, wheel discs,
    /// the arm chain.
    fn shapes(&mut self, q: &[f64]) -> (Vec<Poly>, Vec<Poly>, Poly) {
        forward_kinematics(&self.model, &mut self.data, q);
        let base = &self.data.o_m_i[0];
        let edges = box_edges(base, &(Vector3::from(self.box_size) / 2.0));
        let discs = self
            .wheels
            .iter()
            .map(|&(b, axis, r)| {
                let m = &self.data.o_m_i[b];
                let a = (m.rot * axis).normalize();
                let u = a
                    .cross(&Vector3::x())
                    .try_normalize(1e-6)
                    .unwrap_or_else(|| a.cross(&Vector3::y()).normalize());
                let w = a.cross(&u);
                (0..=24)
                    .map(|k| {
                        let t = std::f64::consts::TAU * k as f64 / 24.0;
                        pt(&(m.trans + (u * t.cos() + w * t.sin()) * r))
                    })
                    .collect()
            })
            .collect();
        let mut chain: Poly = Vec::new();
        if let Some(f) = self.mount {
            chain.push(pt(&frame_placement(&self.model, &self.data, f).trans));
        }
        chain.extend(self.arm.iter().map(|&b| pt(&self.data.o_m_i[b].trans)));
        chain.push(pt(
            &frame_placement(&self.model, &self.data, self.tool).trans
        ));
        (edges, discs, chain)
    }

    fn draw<DB: DrawingBackend>(
        &mut self,
        area: &DrawingArea<DB, plotters::coord::Shift>,
        frame: &Frame,
        title: &str,
    ) -> anyhow::Result<()>
    where
        DB::ErrorType: 'static,
    {
        let (edges, discs, chain) = self.shapes(&frame.q);
        register_font()?;
        let font = ("sans-serif", 18).into_font();
        let mut chart = ChartBuilder::on(area)
            .caption(title, font)
            .margin(4)
            .build_cartesian_3d(-1.0..1.0, -0.6..1.4, -0.2..1.8)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        chart.with_projection(|mut p| {
            p.yaw = 0.7;
            p.pitch = 0.35;
            p.scale = 0.85;
            p.into_matrix()
        });
        chart
            .configure_axes()
            .light_grid_style(BLACK.mix(0.08))
            .max_light_lines(2)
            .draw()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e}");
        for e in edges {
            chart
                .draw_series(LineSeries::new(e, BLUE.stroke_width(2)))
                .map_err(err)?;
        }
        for d in discs {
            chart
                .draw_series(LineSeries::new(d, GREEN.stroke_width(2)))
                .map_err(err)?;
        }
        chart
            .draw_series(LineSeries::new(chain, RED.stroke_width(3)))
            .map_err(err)?;
        let [x, y, z] = frame.target;
        let s = 0.05;
        for (a, b) in [
            ((x - s, y, z), (x + s, y, z)),
            ((x, y - s, z), (x, y + s, z)),
            ((x, y, z - s), (x, y, z + s)),
        ] {
            chart
                .draw_series(LineSeries::new([a, b], BLACK.stroke_width(2)))
                .map_err(err)?;
        }
        if let Some(client) = &frame.client_frame {
            let colour = if frame.held {
                RGBColor(0, 150, 0)
            } else {
                MAGENTA
            };
            for (placement, half) in &self.client_boxes {
                for e in box_edges(&client.compose(placement), half) {
                    chart
                        .draw_series(LineSeries::new(e, colour.stroke_width(2)))
                        .map_err(err)?;
                }
            }
        }
        if let Some([cx, cy, cz]) = frame.client {
            // The client's centre and the handle to the fixture it turns.
            chart
                .draw_series(LineSeries::new(
                    [(cx, cy, cz), (x, y, z)],
                    MAGENTA.stroke_width(3),
                ))
                .map_err(err)?;
            chart
                .draw_series(std::iter::once(Circle::new(
                    (cx, cy, cz),
                    4,
                    MAGENTA.filled(),
                )))
                .map_err(err)?;
        }
        Ok(())
    }

    /// One frame as `width x height` RGB pixels, row-major from the top left
    /// (3 bytes a pixel): what `rgb_array` rendering of the Python package shows.
    pub fn render_rgb(
        &mut self,
        frame: &Frame,
        width: u32,
        height: u32,
    ) -> anyhow::Result<Vec<u8>> {
        let mut pixels = vec![0u8; width as usize * height as usize * 3];
        {
            let root = BitMapBackend::with_buffer(&mut pixels, (width, height)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
            self.draw(&root, frame, &caption(frame))?;
            root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        Ok(pixels)
    }

    /// Six snapshots (first, four evenly between, last) in one PNG.
    pub fn figure(&mut self, frames: &[Frame], path: &Path) -> anyhow::Result<()> {
        anyhow::ensure!(!frames.is_empty(), "no frames to draw");
        let root = BitMapBackend::new(path, (1500, 1000)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        let n = frames.len() - 1;
        for (k, area) in root.split_evenly((2, 3)).iter().enumerate() {
            let f = &frames[k * n / 5];
            self.draw(area, f, &caption(f))?;
        }
        root.present()
            .with_context(|| format!("unable to write {}", path.display()))
    }

    /// The whole episode as an animated GIF (at most 80 frames, 80 ms each).
    pub fn gif(&mut self, frames: &[Frame], path: &Path) -> anyhow::Result<()> {
        anyhow::ensure!(!frames.is_empty(), "no frames to draw");
        let root = BitMapBackend::gif(path, (560, 480), 80)
            .map_err(|e| anyhow::anyhow!("unable to start {}: {e}", path.display()))?
            .into_drawing_area();
        let stride = frames.len().div_ceil(80);
        for f in frames.iter().step_by(stride).chain(frames.last()) {
            root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
            self.draw(&root, f, &caption(f))?;
            root.present()
                .with_context(|| format!("unable to write {}", path.display()))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    //! The drawn shapes are the robot's: at a tumbled configuration every box
    //! edge has one of the URDF box's lengths, every wheel-disc point lies at the
    //! wheel's radius from its centre in the plane normal to its axis, and the
    //! arm chain ends at the tool frame (tolerance 1e-9 m).
    use super::*;
    use crate::env::Env;

    #[test]
    fn shapes_match_the_urdf_geometry() {
        let config = RunConfig::paper();
        let mut s = Staging::new(&config).unwrap();
        let mut env = Env::new(&config, 0, 0).unwrap();
        let mut state = env.state().clone();
        let r = nalgebra::UnitQuaternion::from_euler_angles(0.7, -0.4, 2.1);
        state
            .q
            .rows_mut(3, 4)
            .copy_from_slice(&[r.i, r.j, r.k, r.w]);
        state.q[7] = 1.3; // a wheel angle
        state.q[11] = -0.9; // an arm joint
        env.set_state(state.clone());
        let (edges, discs, chain) = s.shapes(state.q.as_slice());
        assert_eq!(edges.len(), 12);
        let len = |a: (f64, f64, f64), b: (f64, f64, f64)| {
            ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2) + (a.2 - b.2).powi(2)).sqrt()
        };
        for e in &edges {
            let l = len(e[0], e[1]);
            assert!(s.box_size.iter().any(|&b| (l - b).abs() < 1e-9), "edge {l}");
        }
        assert_eq!(discs.len(), 3);
        for (d, &(b, axis, radius)) in discs.iter().zip(&s.wheels) {
            let m = &s.data.o_m_i[b];
            let a = m.rot * axis;
            for &p in d {
                let v = Vector3::new(p.0, p.1, p.2) - m.trans;
                assert!((v.norm() - radius).abs() < 1e-9);
                assert!(v.dot(&a).abs() < 1e-9);
            }
        }
        let tool = env.tool_pose().trans;
        assert!(len(*chain.last().unwrap(), (tool.x, tool.y, tool.z)) < 1e-9);
    }
}
