//! The linkage as a viewer draws it: the five bars at a truth sample, from the configured
//! links and the true joint angles, as a `foxglove.SceneUpdate` in frame `pantograph`. The live
//! view sends it thinned to the viewer's rate; recordings keep it at [`RECORDED_SCENE_HZ`] of
//! sample time ([`RecordedScene`]), so that a replay in a viewer shows the mechanism too.

use foxglove::messages::{
    line_primitive, Color, LinePrimitive, Point3, Pose, Quaternion, SceneEntity, SceneUpdate,
    SpherePrimitive, Vector3,
};
use foxglove::Encode;
use nalgebra::Vector2;
use panto_model::kinematics::e;
use panto_model::{Config, Links};
use panto_protocol::{ControllerChange, ControllerEvent, Truth};
use panto_recording::recording::{ChannelSchema, TruthChannel};

/// The five-bar linkage at a truth sample, in metres in the robot's plane (joint 1 at the
/// origin, joint 4 at (l0, 0)): the bases, the elbows from the true joint angles, the true end
/// effector, and the reference when there is one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Linkage {
    pub header: panto_protocol::Header,
    pub bases_m: [[f64; 2]; 2],
    pub elbows_m: [[f64; 2]; 2],
    pub end_effector_m: [f64; 2],
    pub reference_m: Option<[f64; 2]>,
}

impl Linkage {
    /// The linkage of `truth`: the elbows from the joint angles and the proximal links of
    /// `links`, the distal links to the true end effector.
    pub fn of(links: &Links, truth: &Truth, reference_m: Option<[f64; 2]>) -> Linkage {
        let base4 = Vector2::new(links.l0_m, 0.0);
        let elbow1 = links.l1_m * e(truth.q_rad[0]);
        let elbow4 = base4 + links.l4_m * e(truth.q_rad[1]);
        Linkage {
            header: truth.header,
            bases_m: [[0.0, 0.0], base4.into()],
            elbows_m: [elbow1.into(), elbow4.into()],
            end_effector_m: truth.position_m,
            reference_m,
        }
    }
}

fn point(p: [f64; 2]) -> Point3 {
    Point3 {
        x: p[0],
        y: p[1],
        z: 0.0,
    }
}

fn ball(p: [f64; 2], diameter_m: f64, color: Color) -> SpherePrimitive {
    SpherePrimitive {
        pose: Some(Pose {
            position: Some(Vector3 {
                x: p[0],
                y: p[1],
                z: 0.0,
            }),
            orientation: Some(Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            }),
        }),
        size: Some(Vector3 {
            x: diameter_m,
            y: diameter_m,
            z: diameter_m,
        }),
        color: Some(color),
    }
}

/// The linkage as a scene in frame `pantograph` (metres): the five links as one line strip
/// (base 1, elbow 1, end effector, elbow 4, base 4), the joints as spheres, the reference red.
pub fn scene(l: &Linkage) -> SceneUpdate {
    let grey = Color {
        r: 0.6,
        g: 0.6,
        b: 0.65,
        a: 1.0,
    };
    let mut spheres: Vec<SpherePrimitive> = l
        .bases_m
        .iter()
        .chain(&l.elbows_m)
        .map(|p| ball(*p, 0.003, grey))
        .collect();
    spheres.push(ball(
        l.end_effector_m,
        0.002,
        Color {
            r: 0.2,
            g: 0.5,
            b: 1.0,
            a: 1.0,
        },
    ));
    if let Some(r) = l.reference_m {
        spheres.push(ball(
            r,
            0.0015,
            Color {
                r: 1.0,
                g: 0.2,
                b: 0.2,
                a: 1.0,
            },
        ));
    }
    let strip = [
        l.bases_m[0],
        l.elbows_m[0],
        l.end_effector_m,
        l.elbows_m[1],
        l.bases_m[1],
    ];
    SceneUpdate {
        deletions: vec![],
        entities: vec![SceneEntity {
            frame_id: "pantograph".into(),
            id: "linkage".into(),
            frame_locked: true,
            lines: vec![LinePrimitive {
                r#type: line_primitive::Type::LineStrip as i32,
                pose: None,
                thickness: 0.001,
                scale_invariant: false,
                points: strip.into_iter().map(point).collect(),
                color: Some(grey),
                colors: vec![],
                indices: vec![],
            }],
            spheres,
            ..Default::default()
        }],
    }
}

/// How often of sample time a recording keeps the linkage's scene (a viewer's frame rate; at
/// the control rate the scenes would outweigh the streams).
pub const RECORDED_SCENE_HZ: f64 = 50.0;

/// The linkage's scene in a recording (`panto/<robot>/view/linkage`), drawn with the links of
/// the configuration each controller start announces (its `Fresh` event), one scene per
/// 1/[`RECORDED_SCENE_HZ`] of sample time; none before the first start.
#[derive(Debug, Default)]
pub struct RecordedScene {
    links: Option<Links>,
    next_ns: Option<u64>,
}

impl RecordedScene {
    /// A boxed one, for [`panto_recording::recording::RecordingWriter::with_truth_channel`].
    pub fn boxed() -> Box<dyn TruthChannel> {
        Box::new(RecordedScene::default())
    }
}

impl TruthChannel for RecordedScene {
    fn name(&self) -> &'static str {
        "linkage"
    }

    fn schema(&self) -> ChannelSchema {
        let schema = SceneUpdate::get_schema();
        ChannelSchema {
            name: schema
                .as_ref()
                .map_or("foxglove.SceneUpdate".into(), |s| s.name.clone()),
            encoding: schema.as_ref().map_or("".into(), |s| s.encoding.clone()),
            data: schema.map_or(Vec::new(), |s| s.data.into_owned()),
            message_encoding: SceneUpdate::get_message_encoding(),
        }
    }

    fn event(&mut self, event: &ControllerEvent) {
        if let ControllerChange::Fresh { config_toml, .. } = &event.change {
            // A configuration that does not read (or none, in a test) keeps the links before.
            if let Ok(config) = Config::from_toml_str(config_toml, "the controller's event") {
                self.links = Some(config.robot.links);
            }
            self.next_ns = None;
        }
    }

    fn truth(&mut self, truth: &Truth, reference_m: Option<[f64; 2]>) -> Option<Vec<u8>> {
        let links = self.links?;
        let at = truth.header.stamp_ns;
        // A new run restarts sample time.
        if self
            .next_ns
            .is_some_and(|next| at < next && next - at <= period_ns())
        {
            return None;
        }
        self.next_ns = Some(at + period_ns());
        let mut bytes = Vec::new();
        scene(&Linkage::of(&links, truth, reference_m))
            .encode(&mut bytes)
            .ok()?;
        Some(bytes)
    }
}

fn period_ns() -> u64 {
    (1e9 / RECORDED_SCENE_HZ) as u64
}

#[cfg(test)]
mod tests {
    use super::*;
    use panto_protocol::Header;

    fn norm(v: [f64; 2]) -> f64 {
        v[0].hypot(v[1])
    }

    fn truth_at(seq: u64, q: [f64; 2]) -> Truth {
        Truth {
            header: Header::new(seq, seq * 100_000),
            q_rad: q,
            qd_rad_s: [0.0; 2],
            position_m: [0.015, 0.065],
            torque_nm: [0.0; 2],
        }
    }

    #[test]
    fn the_linkage_closes_at_the_true_end_effector_with_the_links_given() {
        let mut links = Links::PAPER;
        links.l1_m *= 1.01;
        links.l0_m *= 0.99;
        let q = [1.2, 1.9];
        let pose = panto_model::kinematics::forward(&links, Vector2::from(q)).unwrap();
        let mut t = truth_at(0, q);
        t.position_m = pose.position_m.into();
        let linkage = Linkage::of(&links, &t, None);
        for (elbow, length) in linkage.elbows_m.iter().zip([links.l2_m, links.l3_m]) {
            let d = norm([elbow[0] - t.position_m[0], elbow[1] - t.position_m[1]]);
            assert!(
                (d - length).abs() < 1e-9,
                "distal link {d} m, expected {length} m"
            );
        }
        assert_eq!(linkage.bases_m[1], [links.l0_m, 0.0]);
    }

    #[test]
    fn a_recording_keeps_a_scene_per_fiftieth_of_a_second_with_the_announced_links() {
        let mut recorded = RecordedScene::default();
        let q = [1.2, 1.9];
        // Before a controller start: no links, no scene.
        assert_eq!(recorded.truth(&truth_at(0, q), None), None);
        let config = Config::default_config().unwrap();
        let fresh = panto_controller::requests::fresh_change(
            &panto_controller::Controller::from_config(
                &config,
                panto_controller::Case::TaskDob.mode(),
            )
            .unwrap(),
            true,
            toml::to_string(&config).unwrap(),
        );
        recorded.event(&ControllerEvent {
            header: Header::new(0, 0),
            change: fresh,
        });
        // 10 kHz for 0.1 s: five scenes.
        let kept = (0..1000u64)
            .filter(|&k| recorded.truth(&truth_at(k, q), None).is_some())
            .count();
        assert_eq!(kept, 5);
        let bytes = recorded
            .truth(&truth_at(2000, q), Some([0.015, 0.065]))
            .unwrap();
        assert!(bytes.len() > 100, "{} bytes", bytes.len());
        let schema = recorded.schema();
        assert_eq!(
            (
                schema.name.as_str(),
                schema.encoding.as_str(),
                schema.message_encoding.as_str()
            ),
            ("foxglove.SceneUpdate", "protobuf", "protobuf")
        );
        assert!(!schema.data.is_empty());
    }
}
