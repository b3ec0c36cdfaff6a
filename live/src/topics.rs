//! The Foxglove topics of a flight, built once for both sinks: the live view ([`crate::server`])
//! and `trace.mcap` (`bench::outputs`). A recording and the live view therefore carry the same
//! topics, schemas and encodings; where the live view knows less than the recording (the truth
//! stream carries no per-tick round trip or wake-up), a field is absent, never made up.
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/truth` | `quadstep.Truth` (JSON) | true state, applied F, M, Ω, flags, running counts |
//! | `/reference` | `quadstep.Reference` (JSON) | x_d, z_d and the tracking errors (Figures 5, 6) |
//! | `/command/applied` | `quadstep.AppliedCommand` (JSON) | what the plant applied: F, M, Ω₁, Ω₂, held, saturated |
//! | `/latency` | `quadstep.Latency` (JSON) | per tick (live: worst of a window): publication jitter, budget, misses; recording: round trip and wake-up too |
//! | `/tf` | `foxglove.FrameTransforms` | world → body (x, z in the plane, θ about y), body → rotor1, rotor2 |
//! | `/scene` | `foxglove.SceneUpdate` | the vehicle: arm, rotors, thrust arrows; the reference point |
//! | `/log` | `foxglove.Log` | deadline misses and failsafe, as they start and end |
//! | `/events` | `foxglove.Event` | each run of deadline misses and each failsafe period, as a time span |
//!
//! The quad (`sim.vehicle = "quad"`) has the same topics; its JSON ones have the quad's own
//! schemas (`quadstep.QuadTruth`: x, y, z, their velocities, the quaternion, roll, pitch, yaw,
//! the body rates p, q, r, F, Mx, My, Mz, Ω₁…Ω₄; `quadstep.QuadReference`: x_d, y_d, z_d, ψ_d
//! and the errors; `quadstep.QuadAppliedCommand`), `/tf` is world → body (its position and
//! quaternion) and body → rotor1…rotor4 where the Vehicle puts them, and `/scene` draws its arms,
//! four rotors with their thrust arrows, and the reference point in 3-D.
//!
//! Log time is simulated time (t = k·h), as in the rest of `trace.mcap`.

use common::config::PlantParams;
use common::vehicle::Kind;
use common::wire::{slot, Truth, FLAG_FAILSAFE, FLAG_HELD, FLAG_SATURATED, FLAG_SKIPPED};
use foxglove::messages::{
    ArrowPrimitive, Color, CubePrimitive, CylinderPrimitive, Event, FrameTransform, FrameTransforms, KeyValuePair, Log,
    Pose, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3,
};
use foxglove::Encode;
use serde_json::{json, Map, Value};

/// One topic of the live view and of `trace.mcap`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    /// `/truth`.
    Truth,
    /// `/reference`.
    Reference,
    /// `/command/applied`.
    Applied,
    /// `/latency`.
    Latency,
    /// `/tf`.
    Tf,
    /// `/scene`.
    Scene,
    /// `/log`.
    Log,
    /// `/events`.
    Events,
}

/// A topic's schema as a sink declares it (MCAP schema + channel, or a WebSocket advertisement).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicSchema {
    /// Topic name.
    pub topic: &'static str,
    /// Message encoding (`json` or `protobuf`).
    pub message_encoding: &'static str,
    /// Schema name (`quadstep.Truth`, `foxglove.FrameTransforms`, …).
    pub schema_name: String,
    /// Schema encoding (`jsonschema` or `protobuf`).
    pub schema_encoding: String,
    /// Schema data (a JSON schema, or a protobuf file descriptor set).
    pub schema: Vec<u8>,
}

const NUMBER: &str = "number";
const INTEGER: &str = "integer";
const BOOLEAN: &str = "boolean";

const TRUTH_FIELDS: [(&str, &str); 16] = [
    ("tick", INTEGER),
    ("t", NUMBER),
    ("flags", INTEGER),
    ("x", NUMBER),
    ("z", NUMBER),
    ("theta", NUMBER),
    ("xdot", NUMBER),
    ("zdot", NUMBER),
    ("thetadot", NUMBER),
    ("f", NUMBER),
    ("m", NUMBER),
    ("omega1", NUMBER),
    ("omega2", NUMBER),
    ("on_time", INTEGER),
    ("deadline_misses", INTEGER),
    ("failsafe", BOOLEAN),
];

const REFERENCE_FIELDS: [(&str, &str); 6] =
    [("tick", INTEGER), ("t", NUMBER), ("x_d", NUMBER), ("z_d", NUMBER), ("e_x", NUMBER), ("e_z", NUMBER)];

const APPLIED_FIELDS: [(&str, &str); 8] = [
    ("tick", INTEGER),
    ("t", NUMBER),
    ("f", NUMBER),
    ("m", NUMBER),
    ("omega1", NUMBER),
    ("omega2", NUMBER),
    ("held", BOOLEAN),
    ("saturated", BOOLEAN),
];

const QUAD_TRUTH_FIELDS: [(&str, &str); 32] = [
    ("tick", INTEGER),
    ("t", NUMBER),
    ("flags", INTEGER),
    ("x", NUMBER),
    ("y", NUMBER),
    ("z", NUMBER),
    ("xdot", NUMBER),
    ("ydot", NUMBER),
    ("zdot", NUMBER),
    ("qw", NUMBER),
    ("qx", NUMBER),
    ("qy", NUMBER),
    ("qz", NUMBER),
    ("roll", NUMBER),
    ("pitch", NUMBER),
    ("yaw", NUMBER),
    ("p", NUMBER),
    ("q", NUMBER),
    ("r", NUMBER),
    ("f", NUMBER),
    ("mx", NUMBER),
    ("my", NUMBER),
    ("mz", NUMBER),
    ("omega1", NUMBER),
    ("omega2", NUMBER),
    ("omega3", NUMBER),
    ("omega4", NUMBER),
    ("on_time", INTEGER),
    ("deadline_misses", INTEGER),
    ("failsafe", BOOLEAN),
    ("tilt", NUMBER),
    ("speed", NUMBER),
];

const QUAD_REFERENCE_FIELDS: [(&str, &str); 10] = [
    ("tick", INTEGER),
    ("t", NUMBER),
    ("x_d", NUMBER),
    ("y_d", NUMBER),
    ("z_d", NUMBER),
    ("psi_d", NUMBER),
    ("e_x", NUMBER),
    ("e_y", NUMBER),
    ("e_z", NUMBER),
    ("e_psi", NUMBER),
];

const QUAD_APPLIED_FIELDS: [(&str, &str); 12] = [
    ("tick", INTEGER),
    ("t", NUMBER),
    ("f", NUMBER),
    ("mx", NUMBER),
    ("my", NUMBER),
    ("mz", NUMBER),
    ("omega1", NUMBER),
    ("omega2", NUMBER),
    ("omega3", NUMBER),
    ("omega4", NUMBER),
    ("held", BOOLEAN),
    ("saturated", BOOLEAN),
];

const LATENCY_FIELDS: [(&str, &str); 10] = [
    ("tick", INTEGER),
    ("t", NUMBER),
    ("publish_jitter_us", NUMBER),
    ("round_trip_us", NUMBER),
    ("wake_lateness_us", NUMBER),
    ("budget_us", NUMBER),
    ("missed", BOOLEAN),
    ("misses", INTEGER),
    ("skipped", BOOLEAN),
    ("window_ticks", INTEGER),
];

fn json_schema(title: &str, fields: &[(&str, &str)]) -> Vec<u8> {
    let props: Map<String, Value> = fields.iter().map(|(k, t)| (k.to_string(), json!({ "type": t }))).collect();
    // A map of plain values always serialises.
    serde_json::to_vec(&json!({ "title": title, "type": "object", "properties": props })).unwrap_or_default()
}

fn protobuf_schema<T: Encode>(topic: &'static str) -> TopicSchema {
    // The well-known types of the SDK always carry their schema.
    let s = T::get_schema().map(|s| (s.name, s.encoding, s.data.into_owned())).unwrap_or_default();
    TopicSchema { topic, message_encoding: "protobuf", schema_name: s.0, schema_encoding: s.1, schema: s.2 }
}

impl Topic {
    /// Every topic, in the order sinks declare them.
    pub const ALL: [Topic; 8] = [
        Topic::Truth,
        Topic::Reference,
        Topic::Applied,
        Topic::Latency,
        Topic::Tf,
        Topic::Scene,
        Topic::Log,
        Topic::Events,
    ];

    /// The topic name.
    pub fn name(self) -> &'static str {
        match self {
            Topic::Truth => "/truth",
            Topic::Reference => "/reference",
            Topic::Applied => "/command/applied",
            Topic::Latency => "/latency",
            Topic::Tf => "/tf",
            Topic::Scene => "/scene",
            Topic::Log => "/log",
            Topic::Events => "/events",
        }
    }

    /// Index in [`Topic::ALL`].
    pub fn index(self) -> usize {
        Topic::ALL.iter().position(|t| *t == self).unwrap_or(0)
    }

    /// The topic's schema and encodings for the planar vehicle.
    pub fn schema(self) -> TopicSchema {
        self.schema_for(Kind::Planar)
    }

    /// The topic's schema and encodings for a vehicle of `kind`.
    pub fn schema_for(self, kind: Kind) -> TopicSchema {
        let json = |name: &str, fields: &[(&str, &str)]| TopicSchema {
            topic: self.name(),
            message_encoding: "json",
            schema_name: name.to_string(),
            schema_encoding: "jsonschema".to_string(),
            schema: json_schema(name, fields),
        };
        let quad = kind == Kind::Quad;
        match self {
            Topic::Truth if quad => json("quadstep.QuadTruth", &QUAD_TRUTH_FIELDS),
            Topic::Reference if quad => json("quadstep.QuadReference", &QUAD_REFERENCE_FIELDS),
            Topic::Applied if quad => json("quadstep.QuadAppliedCommand", &QUAD_APPLIED_FIELDS),
            Topic::Truth => json("quadstep.Truth", &TRUTH_FIELDS),
            Topic::Reference => json("quadstep.Reference", &REFERENCE_FIELDS),
            Topic::Applied => json("quadstep.AppliedCommand", &APPLIED_FIELDS),
            Topic::Latency => json("quadstep.Latency", &LATENCY_FIELDS),
            Topic::Tf => protobuf_schema::<FrameTransforms>(self.name()),
            Topic::Scene => protobuf_schema::<SceneUpdate>(self.name()),
            Topic::Log => protobuf_schema::<Log>(self.name()),
            Topic::Events => protobuf_schema::<Event>(self.name()),
        }
    }
}

/// One encoded message of a topic at a log time.
#[derive(Debug, Clone, PartialEq)]
pub struct Message {
    /// The topic.
    pub topic: Topic,
    /// Log time (ns of simulated time).
    pub log_time_ns: u64,
    /// The encoded message (JSON text or protobuf bytes).
    pub data: Vec<u8>,
}

/// What a sink knows of one tick's timing. The live view knows only what the truth stream
/// carries; the recording (the plant's records) knows the round trip and the wake-up too.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickTiming {
    /// When the tick's truth was published after the tick grid's best tick (µs): how much later
    /// than the earliest-finishing tick this one finished (wake-up + wait for the command + RK4).
    /// `None` at free pace (no tick grid).
    pub publish_jitter_us: Option<f64>,
    /// Round trip, sample sent → command accepted (µs); recording only.
    pub round_trip_us: Option<f64>,
    /// Wake-up lateness after t_k (µs); recording only.
    pub wake_lateness_us: Option<f64>,
    /// The controller's budget `lockstep.budget_us` (µs).
    pub budget_us: f64,
    /// Ticks without a fresh command in this message's window (the truth's counter moved by this).
    pub misses: u64,
    /// Ticks this message stands for (1 in the recording; the live view's decimation window).
    pub window_ticks: u64,
}

/// The offset of a truth's publication from the tick grid, `stamp − k·h` (ns); its minimum over
/// a flight is the grid's phase plus the best tick's lateness.
pub fn grid_offset_ns(stamp_ns: u64, tick: u64, period_ns: u64) -> i128 {
    stamp_ns as i128 - tick as i128 * period_ns as i128
}

/// The vehicle's geometry for the 3D view, from the plant's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    /// Which vehicle: what the topics carry and how it is drawn.
    pub kind: Kind,
    /// Arm length L (m). Planar: rotor 1 (the one that gives +M) at −L on the body x axis, rotor 2
    /// at +L.
    pub arm: f64,
    /// How many rotors act.
    pub rotors: usize,
    /// Each rotor's position in the body frame (x forward, y left; m), motor order.
    pub rotor_pos: [[f64; 2]; 4],
    /// Thrust coefficient C_T (N/(rad/s)²).
    pub c_t: f64,
    /// Hover thrust of one rotor, m·g/rotors (N): an arrow of [`THRUST_ARROW_AT_HOVER`] m.
    pub hover_thrust: f64,
}

/// Length of a rotor's thrust arrow at hover thrust (m).
pub const THRUST_ARROW_AT_HOVER: f64 = 0.15;

impl Geometry {
    /// The geometry of a plant.
    pub fn of(p: &PlantParams) -> Self {
        Self {
            kind: Kind::Planar,
            arm: p.l,
            rotors: 2,
            rotor_pos: [[-p.l, 0.0], [p.l, 0.0], [0.0; 2], [0.0; 2]],
            c_t: p.c_t,
            hover_thrust: 0.5 * p.m * p.g,
        }
    }

    /// The geometry of a quad: its rotors where its layout puts them (Betaflight's order).
    pub fn of_quad(q: &common::quad::QuadParams) -> Result<Self, common::ConfigError> {
        let g = common::quad::Geometry::new(q)?;
        Ok(Self {
            kind: Kind::Quad,
            arm: q.l,
            rotors: 4,
            rotor_pos: g.rotors.map(|r| r.pos),
            c_t: q.c_t,
            hover_thrust: 0.25 * q.m * q.g,
        })
    }

    /// The geometry of the vehicle a config flies (`sim.vehicle`).
    pub fn of_config(c: &common::Config) -> Result<Self, common::ConfigError> {
        match c.sim.vehicle {
            Kind::Planar => Ok(Self::of(&c.plant)),
            Kind::Quad => Self::of_quad(&c.quad),
        }
    }
}

/// Roll, pitch, yaw (rad; Z-Y-X Euler angles) of a unit quaternion w, x, y, z (body to world).
pub fn euler(q: [f64; 4]) -> [f64; 3] {
    let [w, x, y, z] = q;
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

/// The quaternion slots of a truth.
fn quat(tr: &Truth) -> [f64; 4] {
    let s = &tr.state;
    [s[slot::QUAT], s[slot::QUAT + 1], s[slot::QUAT + 2], s[slot::QUAT + 3]]
}

fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000).min(u32::MAX as u64) as u32, (ns % 1_000_000_000) as u32)
}

/// Log time (ns) of simulated time `t` (s).
pub fn log_time_ns(t: f64) -> u64 {
    (t.max(0.0) * 1e9).round() as u64
}

fn vec3(x: f64, y: f64, z: f64) -> Option<Vector3> {
    Some(Vector3 { x, y, z })
}

/// The rotation by θ about +y (the plane's normal): body z (thrust) goes to (sin θ, 0, cos θ),
/// as in (9)–(10); a positive M turns it this way by (11).
fn about_y(theta: f64) -> Option<Quaternion> {
    let (s, c) = (0.5 * theta).sin_cos();
    Some(Quaternion { x: 0.0, y: s, z: 0.0, w: c })
}

fn pose(x: f64, y: f64, z: f64, q: Option<Quaternion>) -> Option<Pose> {
    Some(Pose { position: vec3(x, y, z), orientation: q.or(Some(Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 })) })
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

fn encode<T: Encode>(m: &T) -> Vec<u8> {
    let mut buf = Vec::with_capacity(m.encoded_len().unwrap_or(256));
    // Encoding into a growable Vec never runs out of space.
    let _ = m.encode(&mut buf);
    buf
}

fn to_json(v: &Value) -> Vec<u8> {
    serde_json::to_vec(v).unwrap_or_default()
}

fn finite_or_null(x: f64) -> Value {
    if x.is_finite() {
        json!(x)
    } else {
        Value::Null
    }
}

/// `/truth` of one tick of the quad.
pub fn quad_truth_json(tr: &Truth, t: f64) -> Vec<u8> {
    let s = &tr.state;
    let n = finite_or_null;
    let q = quat(tr);
    let [roll, pitch, yaw] = euler(q);
    let tilt = (1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2])).clamp(-1.0, 1.0).acos();
    let speed = (s[slot::VEL].powi(2) + s[slot::VEL + 1].powi(2) + s[slot::VEL + 2].powi(2)).sqrt();
    to_json(&json!({
        "tick": tr.header.tick, "t": t, "flags": tr.header.flags,
        "x": n(s[0]), "y": n(s[1]), "z": n(s[2]), "xdot": n(s[3]), "ydot": n(s[4]), "zdot": n(s[5]),
        "qw": n(q[0]), "qx": n(q[1]), "qy": n(q[2]), "qz": n(q[3]),
        "roll": n(roll), "pitch": n(pitch), "yaw": n(yaw),
        "p": n(s[slot::RATE]), "q": n(s[slot::RATE + 1]), "r": n(s[slot::RATE + 2]),
        "f": tr.f, "mx": tr.torque[0], "my": tr.torque[1], "mz": tr.torque[2],
        "omega1": tr.omega[0], "omega2": tr.omega[1], "omega3": tr.omega[2], "omega4": tr.omega[3],
        "on_time": tr.on_time, "deadline_misses": tr.deadline_misses,
        "failsafe": tr.header.flags & FLAG_FAILSAFE != 0,
        "tilt": n(tilt), "speed": n(speed),
    }))
}

/// `/truth` of one tick.
pub fn truth_json(tr: &Truth, t: f64) -> Vec<u8> {
    to_json(&json!({
        "tick": tr.header.tick, "t": t, "flags": tr.header.flags,
        "x": finite_or_null(tr.state().x), "z": finite_or_null(tr.state().z), "theta": finite_or_null(tr.state().theta),
        "xdot": finite_or_null(tr.state().xdot), "zdot": finite_or_null(tr.state().zdot), "thetadot": finite_or_null(tr.state().thetadot),
        "f": tr.f, "m": tr.torque[1], "omega1": tr.omega[0], "omega2": tr.omega[1],
        "on_time": tr.on_time, "deadline_misses": tr.deadline_misses,
        "failsafe": tr.header.flags & FLAG_FAILSAFE != 0,
    }))
}

/// `/reference` of one tick of the quad: x_d, y_d, z_d, ψ_d and the true tracking errors (the
/// yaw error wrapped to (−π, π]).
pub fn quad_reference_json(tr: &Truth, t: f64, r: [f64; 4]) -> Vec<u8> {
    let s = &tr.state;
    let pi = std::f64::consts::PI;
    let e_psi = (euler(quat(tr))[2] - r[3] + pi).rem_euclid(2.0 * pi) - pi;
    to_json(&json!({
        "tick": tr.header.tick, "t": t, "x_d": r[0], "y_d": r[1], "z_d": r[2], "psi_d": r[3],
        "e_x": finite_or_null(s[0] - r[0]), "e_y": finite_or_null(s[1] - r[1]), "e_z": finite_or_null(s[2] - r[2]),
        "e_psi": finite_or_null(e_psi),
    }))
}

/// `/command/applied` of one tick of the quad: what the plant applied over [t, t + h).
pub fn quad_applied_json(tr: &Truth, t: f64) -> Vec<u8> {
    let f = tr.header.flags;
    to_json(&json!({
        "tick": tr.header.tick, "t": t, "f": tr.f, "mx": tr.torque[0], "my": tr.torque[1], "mz": tr.torque[2],
        "omega1": tr.omega[0], "omega2": tr.omega[1], "omega3": tr.omega[2], "omega4": tr.omega[3],
        "held": f & FLAG_HELD != 0, "saturated": f & FLAG_SATURATED != 0,
    }))
}

/// `/reference` of one tick: the desired position and the true tracking errors.
pub fn reference_json(tr: &Truth, t: f64, (x_d, z_d): (f64, f64)) -> Vec<u8> {
    to_json(&json!({
        "tick": tr.header.tick, "t": t, "x_d": x_d, "z_d": z_d,
        "e_x": finite_or_null(tr.state().x - x_d), "e_z": finite_or_null(tr.state().z - z_d),
    }))
}

/// `/command/applied` of one tick: what the plant applied over [t, t + h).
pub fn applied_json(tr: &Truth, t: f64) -> Vec<u8> {
    let f = tr.header.flags;
    to_json(&json!({
        "tick": tr.header.tick, "t": t, "f": tr.f, "m": tr.torque[1], "omega1": tr.omega[0], "omega2": tr.omega[1],
        "held": f & FLAG_HELD != 0, "saturated": f & FLAG_SATURATED != 0,
    }))
}

/// `/latency` of one tick (or of the live view's window ending at this tick).
pub fn latency_json(tr: &Truth, t: f64, timing: &TickTiming) -> Vec<u8> {
    let flags = tr.header.flags;
    let mut m = Map::new();
    m.insert("tick".into(), json!(tr.header.tick));
    m.insert("t".into(), json!(t));
    let opt = [
        ("publish_jitter_us", timing.publish_jitter_us),
        ("round_trip_us", timing.round_trip_us),
        ("wake_lateness_us", timing.wake_lateness_us),
    ];
    for (k, v) in opt {
        if let Some(v) = v {
            m.insert(k.into(), json!(v));
        }
    }
    m.insert("budget_us".into(), json!(timing.budget_us));
    m.insert("missed".into(), json!(timing.misses > 0));
    m.insert("misses".into(), json!(timing.misses));
    m.insert("skipped".into(), json!(flags & FLAG_SKIPPED != 0));
    m.insert("window_ticks".into(), json!(timing.window_ticks));
    to_json(&Value::Object(m))
}

/// `/tf` of one tick: world → body, body → rotor1, body → rotor2 (the quad: its pose, and body →
/// rotor1…rotor4 where its geometry puts them).
pub fn transforms(tr: &Truth, t: f64, g: &Geometry) -> FrameTransforms {
    let ts = Some(timestamp(log_time_ns(t)));
    let frame = |parent: &str, child: &str, translation, rotation| FrameTransform {
        timestamp: ts,
        parent_frame_id: parent.to_string(),
        child_frame_id: child.to_string(),
        translation,
        rotation,
    };
    let level = about_y(0.0);
    if g.kind == Kind::Quad {
        let [w, x, y, z] = quat(tr);
        let s = &tr.state;
        let mut transforms = vec![frame("world", "body", vec3(s[0], s[1], s[2]), Some(Quaternion { x, y, z, w }))];
        for (i, p) in g.rotor_pos.iter().take(g.rotors).enumerate() {
            transforms.push(frame("body", ROTOR_FRAMES[i], vec3(p[0], p[1], 0.0), level));
        }
        return FrameTransforms { transforms };
    }
    FrameTransforms {
        transforms: vec![
            frame("world", "body", vec3(tr.state().x, 0.0, tr.state().z), about_y(tr.state().theta)),
            frame("body", "rotor1", vec3(-g.arm, 0.0, 0.0), level),
            frame("body", "rotor2", vec3(g.arm, 0.0, 0.0), level),
        ],
    }
}

/// The frames of the rotors, motor order.
const ROTOR_FRAMES: [&str; 4] = ["rotor1", "rotor2", "rotor3", "rotor4"];

/// The colours of the rotors, motor order (the planar two as they were).
const ROTOR_COLORS: [(f64, f64, f64); 4] =
    [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.58, 0.4, 0.74)];

fn entity(id: &str, frame: &str, ts: Option<Timestamp>) -> SceneEntity {
    SceneEntity {
        timestamp: ts,
        frame_id: frame.to_string(),
        id: id.to_string(),
        frame_locked: true,
        ..SceneEntity::default()
    }
}

/// `/scene` of one tick: the arm in the body frame (the quad: an arm to each rotor and a hub),
/// each rotor's disc and thrust arrow (length [`THRUST_ARROW_AT_HOVER`] at hover thrust) in its
/// frame, the reference point [x_d, y_d, z_d] in the world.
pub fn scene(tr: &Truth, t: f64, r_d: [f64; 4], g: &Geometry) -> SceneUpdate {
    let ts = Some(timestamp(log_time_ns(t)));
    let mut body = entity("vehicle", "body", ts);
    let quad = g.kind == Kind::Quad;
    let grey = color(0.35, 0.35, 0.4, 1.0);
    if quad {
        for p in g.rotor_pos.iter().take(g.rotors) {
            let len = p[0].hypot(p[1]);
            let (s, c) = (0.5 * p[1].atan2(p[0])).sin_cos();
            body.cubes.push(CubePrimitive {
                pose: pose(0.5 * p[0], 0.5 * p[1], 0.0, Some(Quaternion { x: 0.0, y: 0.0, z: s, w: c })),
                size: vec3(len, 0.02, 0.015),
                color: grey,
            });
        }
        body.cubes.push(CubePrimitive { pose: pose(0.0, 0.0, 0.0, None), size: vec3(0.08, 0.06, 0.03), color: grey });
    } else {
        body.cubes.push(CubePrimitive {
            pose: pose(0.0, 0.0, 0.0, None),
            size: vec3(2.0 * g.arm, 0.04, 0.02),
            color: grey,
        });
    }
    // A quad's props fit between its arms; the planar vehicle's as they were drawn.
    let disc = if quad { (1.2 * g.arm).min(0.3) } else { 0.16 };
    // Thrust points up the body z axis: the arrow's +x turned by −90° about y.
    let up = about_y(-std::f64::consts::FRAC_PI_2);
    let rotor = |id: &str, frame: &str, omega: f64, c: Option<Color>| {
        let mut e = entity(id, frame, ts);
        e.cylinders.push(CylinderPrimitive {
            pose: pose(0.0, 0.0, 0.02, None),
            size: vec3(disc, disc, 0.01),
            bottom_scale: 1.0,
            top_scale: 1.0,
            color: c,
        });
        let thrust = g.c_t * omega * omega;
        let len = if g.hover_thrust > 0.0 && thrust.is_finite() {
            (THRUST_ARROW_AT_HOVER * thrust / g.hover_thrust).clamp(0.0, 1.0)
        } else {
            0.0
        };
        e.arrows.push(ArrowPrimitive {
            pose: pose(0.0, 0.0, 0.03, up),
            shaft_length: len,
            shaft_diameter: 0.012,
            head_length: 0.03,
            head_diameter: 0.03,
            color: c,
        });
        e
    };
    let mut reference = entity("reference", "world", ts);
    reference.frame_locked = false;
    reference.spheres.push(SpherePrimitive {
        pose: pose(r_d[0], r_d[1], r_d[2], None),
        size: vec3(0.05, 0.05, 0.05),
        color: color(0.17, 0.63, 0.17, 0.8),
    });
    let mut entities = vec![body];
    for (i, (f, c)) in ROTOR_FRAMES.iter().zip(ROTOR_COLORS).take(g.rotors).enumerate() {
        entities.push(rotor(f, f, tr.omega[i], color(c.0, c.1, c.2, 1.0)));
    }
    entities.push(reference);
    SceneUpdate { deletions: Vec::new(), entities }
}

/// The state topics of one tick (everything but the events): `/truth`, `/reference`,
/// `/command/applied`, `/latency`, `/tf`, `/scene`, for the vehicle of `g`; `reference` is
/// [x_d, y_d, z_d, ψ_d] (the planar vehicle: y_d = ψ_d = 0).
pub fn state_messages(
    tr: &Truth,
    t: f64,
    reference: [f64; 4],
    timing: &TickTiming,
    g: &Geometry,
    out: &mut Vec<Message>,
) {
    let log_time_ns = log_time_ns(t);
    let mut push = |topic, data| out.push(Message { topic, log_time_ns, data });
    if g.kind == Kind::Quad {
        push(Topic::Truth, quad_truth_json(tr, t));
        push(Topic::Reference, quad_reference_json(tr, t, reference));
        push(Topic::Applied, quad_applied_json(tr, t));
    } else {
        push(Topic::Truth, truth_json(tr, t));
        push(Topic::Reference, reference_json(tr, t, (reference[0], reference[2])));
        push(Topic::Applied, applied_json(tr, t));
    }
    push(Topic::Latency, latency_json(tr, t, timing));
    push(Topic::Tf, encode(&transforms(tr, t, g)));
    push(Topic::Scene, encode(&scene(tr, t, reference, g)));
}

/// An open span: since which tick and time, and the counter it started at.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Span {
    tick: u64,
    t: f64,
    count_at_start: u64,
}

/// Deadline misses and failsafe as events, from the truths seen (every tick in the recording;
/// whatever the live view's subscriber caught): a run of misses starts when the truth's miss
/// counter moves and ends at the first truth seen after which it has not; a failsafe period
/// lasts while the failsafe flag is set. Each start and end is a `/log` line; each finished span
/// an `/events` span. The counter, not the flags, decides, so truths the live view lost
/// between two it saw still count.
#[derive(Debug, Clone, Default)]
pub struct EventTracker {
    last_misses: u64,
    last_tick: u64,
    last_t: f64,
    misses: Option<Span>,
    failsafe: Option<Span>,
}

fn log(t: f64, level: foxglove::messages::log::Level, message: String) -> Message {
    let m = Log {
        timestamp: Some(timestamp(log_time_ns(t))),
        level: level as i32,
        message,
        name: "quadstep".to_string(),
        file: String::new(),
        line: 0,
    };
    Message { topic: Topic::Log, log_time_ns: log_time_ns(t), data: encode(&m) }
}

fn span_event(kind: &str, start: &Span, end_tick: u64, end_t: f64, extra: &[(&str, String)]) -> Message {
    let kv = |k: &str, v: String| KeyValuePair { key: k.to_string(), value: v };
    let mut metadata = vec![
        kv("kind", kind.to_string()),
        kv("first_tick", start.tick.to_string()),
        kv("last_tick", end_tick.to_string()),
    ];
    metadata.extend(extra.iter().map(|(k, v)| kv(k, v.clone())));
    let e = Event {
        start_time: Some(timestamp(log_time_ns(start.t))),
        end_time: Some(timestamp(log_time_ns(end_t))),
        metadata,
    };
    Message { topic: Topic::Events, log_time_ns: log_time_ns(end_t), data: encode(&e) }
}

impl EventTracker {
    /// A tracker that has seen nothing.
    pub fn new() -> Self {
        Self::default()
    }

    /// Observes one truth; pushes the `/log` lines and `/events` spans it starts or ends.
    pub fn observe(&mut self, tr: &Truth, t: f64, out: &mut Vec<Message>) {
        use foxglove::messages::log::Level;
        let k = tr.header.tick;
        let moved = tr.deadline_misses > self.last_misses;
        match (moved, self.misses) {
            (true, None) => {
                let s = Span { tick: k, t, count_at_start: self.last_misses };
                self.misses = Some(s);
                out.push(log(t, Level::Warning, format!("deadline miss at tick {k} ({} so far)", tr.deadline_misses)));
            }
            (false, Some(s)) => {
                let n = self.last_misses - s.count_at_start;
                out.push(log(
                    t,
                    Level::Info,
                    format!(
                        "deadline misses over at tick {k}: {n} ticks without a fresh command since tick {}",
                        s.tick
                    ),
                ));
                out.push(span_event("deadline_misses", &s, self.last_tick, self.last_t, &[("ticks", n.to_string())]));
                self.misses = None;
            }
            _ => {}
        }
        let in_failsafe = tr.header.flags & FLAG_FAILSAFE != 0;
        match (in_failsafe, self.failsafe) {
            (true, None) => {
                self.failsafe = Some(Span { tick: k, t, count_at_start: 0 });
                out.push(log(t, Level::Error, format!("failsafe entered at tick {k}")));
            }
            (false, Some(s)) => {
                let n = k - s.tick;
                out.push(log(t, Level::Info, format!("failsafe left at tick {k} after {n} ticks")));
                out.push(span_event("failsafe", &s, self.last_tick, self.last_t, &[("ticks", n.to_string())]));
                self.failsafe = None;
            }
            _ => {}
        }
        self.last_misses = self.last_misses.max(tr.deadline_misses);
        self.last_tick = k;
        self.last_t = t;
    }

    /// Ends the spans still open at the end of the flight (their end is the last truth seen).
    pub fn finish(&mut self, out: &mut Vec<Message>) {
        if let Some(s) = self.misses.take() {
            let n = self.last_misses - s.count_at_start;
            out.push(span_event("deadline_misses", &s, self.last_tick, self.last_t, &[("ticks", n.to_string())]));
        }
        if let Some(s) = self.failsafe.take() {
            let n = self.last_tick + 1 - s.tick;
            out.push(span_event("failsafe", &s, self.last_tick, self.last_t, &[("ticks", n.to_string())]));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::wire::Header;

    fn truth(k: u64, flags: u32, misses: u64) -> Truth {
        Truth { header: Header::new(k, flags, 0), deadline_misses: misses, on_time: k + 1 - misses, ..Truth::default() }
    }

    #[test]
    fn every_topic_has_its_schema_and_the_well_known_ones_are_foxglove_protobuf() {
        for t in Topic::ALL {
            let s = t.schema();
            assert_eq!(s.topic, t.name());
            assert!(!s.schema.is_empty(), "{}", s.topic);
            assert_eq!(Topic::ALL[t.index()], t);
        }
        let tf = Topic::Tf.schema();
        assert_eq!((tf.schema_name.as_str(), tf.schema_encoding.as_str()), ("foxglove.FrameTransforms", "protobuf"));
        assert_eq!(Topic::Scene.schema().schema_name, "foxglove.SceneUpdate");
        assert_eq!(Topic::Log.schema().schema_name, "foxglove.Log");
        assert_eq!(Topic::Events.schema().schema_name, "foxglove.Event");
        let v: Value = serde_json::from_slice(&Topic::Latency.schema().schema).unwrap();
        assert_eq!(v["properties"]["budget_us"]["type"], "number");
    }

    #[test]
    fn the_body_frame_turns_thrust_as_the_dynamics_do_and_rotor1_sits_where_it_gives_plus_m() {
        let g = Geometry::of(&PlantParams::default());
        let theta: f64 = 0.3;
        let s = common::State { x: 1.0, z: 2.0, theta, ..Default::default() };
        let tr = Truth { state: s.to_slots(), ..truth(5, 0, 0) };
        let tf = transforms(&tr, 0.005, &g);
        let q = tf.transforms[0].rotation.unwrap();
        // Rotate body z = (0, 0, 1) by q: (2(xz + wy), 2(yz − wx), 1 − 2(x² + y²)).
        let zx = 2.0 * (q.x * q.z + q.w * q.y);
        let zz = 1.0 - 2.0 * (q.x * q.x + q.y * q.y);
        assert!((zx - theta.sin()).abs() < 1e-12 && (zz - theta.cos()).abs() < 1e-12);
        // Torque about +y of thrust T at (r, 0, 0) is −r·T: +M needs rotor 1 at −L.
        assert_eq!(tf.transforms[1].child_frame_id, "rotor1");
        assert!(tf.transforms[1].translation.unwrap().x < 0.0);
        let t = tf.transforms[0].translation.unwrap();
        assert_eq!((t.x, t.y, t.z), (1.0, 0.0, 2.0));
    }

    /// The quad's `/tf` is its true pose, and its rotor frames sit where the physics puts the
    /// rotors: thrust T up a rotor frame's z at its place gives the torque of the wrench map.
    #[test]
    fn the_quads_frames_are_its_pose_and_its_rotors_where_the_wrench_map_puts_them() {
        let q = common::quad::QuadParams::default();
        let g = Geometry::of_quad(&q).unwrap();
        let map = common::quad::Geometry::new(&q).unwrap();
        // A pose turned about an oblique axis.
        let (a, axis) = (0.7f64, [0.3f64, -0.5, 0.8]);
        let n = (axis[0].powi(2) + axis[1].powi(2) + axis[2].powi(2)).sqrt();
        let (sa, ca) = (0.5 * a).sin_cos();
        let qt = [ca, sa * axis[0] / n, sa * axis[1] / n, sa * axis[2] / n];
        let mut state = [0.0; common::wire::STATE_SLOTS];
        state[..3].copy_from_slice(&[1.0, -2.0, 3.0]);
        state[slot::QUAT..slot::QUAT + 4].copy_from_slice(&qt);
        let tr = Truth { state, omega: [400.0, 500.0, 600.0, 700.0, 0.0, 0.0, 0.0, 0.0], ..truth(9, 0, 0) };
        let tf = transforms(&tr, 0.009, &g);
        assert_eq!(tf.transforms.len(), 5);
        let body = &tf.transforms[0];
        let (t, r) = (body.translation.unwrap(), body.rotation.unwrap());
        assert_eq!(([t.x, t.y, t.z]), [1.0, -2.0, 3.0]);
        assert_eq!([r.w, r.x, r.y, r.z], qt);
        for (i, f) in tf.transforms[1..].iter().enumerate() {
            assert_eq!((f.parent_frame_id.as_str(), f.child_frame_id.as_str()), ("body", ROTOR_FRAMES[i]));
            let p = f.translation.unwrap();
            // Torque of thrust (0, 0, 1) at (x, y, 0): (y, −x, 0), per unit C_T·Ω².
            assert!((p.y - map.b[1][i] / q.c_t).abs() < 1e-15 && (-p.x - map.b[2][i] / q.c_t).abs() < 1e-15, "{i}");
        }
        // Every JSON message of the quad carries exactly the fields its schema declares.
        let check = |topic: Topic, data: Vec<u8>| {
            let v: Value = serde_json::from_slice(&data).unwrap();
            let schema: Value = serde_json::from_slice(&topic.schema_for(Kind::Quad).schema).unwrap();
            let mut got: Vec<&String> = v.as_object().unwrap().keys().collect();
            let mut want: Vec<&String> = schema["properties"].as_object().unwrap().keys().collect();
            got.sort();
            want.sort();
            assert_eq!(got, want, "{}", topic.name());
            v
        };
        let v = check(Topic::Truth, quad_truth_json(&tr, 0.009));
        let [roll, pitch, yaw] = euler(qt);
        assert_eq!((v["roll"].as_f64(), v["pitch"].as_f64(), v["yaw"].as_f64()), (Some(roll), Some(pitch), Some(yaw)));
        assert_eq!(v["omega4"], 700.0);
        check(Topic::Applied, quad_applied_json(&tr, 0.009));
        let v = check(Topic::Reference, quad_reference_json(&tr, 0.009, [1.5, -2.0, 2.0, yaw + 0.1]));
        assert!((v["e_x"].as_f64().unwrap() + 0.5).abs() < 1e-12 && (v["e_z"].as_f64().unwrap() - 1.0).abs() < 1e-12);
        assert!((v["e_psi"].as_f64().unwrap() + 0.1).abs() < 1e-12, "{v}");
        // The scene: a hub and four arms, four rotors, the reference where it is asked.
        let sc = scene(&tr, 0.009, [1.5, -2.0, 2.0, 0.0], &g);
        assert_eq!(sc.entities.len(), 6);
        assert_eq!(sc.entities[0].cubes.len(), 5);
        let rp = sc.entities[5].spheres[0].pose.unwrap().position.unwrap();
        assert_eq!([rp.x, rp.y, rp.z], [1.5, -2.0, 2.0]);
        // Euler angles of a known attitude: 30° of yaw alone.
        let y30 = 30f64.to_radians();
        let e = euler([(0.5 * y30).cos(), 0.0, 0.0, (0.5 * y30).sin()]);
        assert!(e[0].abs() < 1e-15 && e[1].abs() < 1e-15 && (e[2] - y30).abs() < 1e-15, "{e:?}");
    }

    #[test]
    fn misses_and_failsafe_become_log_lines_and_spans_even_when_truths_were_lost() {
        let mut ev = EventTracker::new();
        let mut out = Vec::new();
        ev.observe(&truth(0, 0, 0), 0.0, &mut out);
        assert!(out.is_empty());
        // Ticks 1..=3 lost; the counter says 2 misses happened.
        ev.observe(&truth(4, FLAG_HELD, 2), 0.004, &mut out);
        ev.observe(&truth(5, FLAG_HELD | FLAG_FAILSAFE, 3), 0.005, &mut out);
        ev.observe(&truth(6, 0, 3), 0.006, &mut out);
        let topics: Vec<Topic> = out.iter().map(|m| m.topic).collect();
        assert_eq!(topics, [Topic::Log, Topic::Log, Topic::Log, Topic::Events, Topic::Log, Topic::Events]);
        let spans: Vec<Event> = out
            .iter()
            .filter(|m| m.topic == Topic::Events)
            .map(|m| <Event as prost::Message>::decode(m.data.as_slice()).unwrap())
            .collect();
        let meta = |e: &Event, k: &str| e.metadata.iter().find(|kv| kv.key == k).unwrap().value.clone();
        assert_eq!(meta(&spans[0], "kind"), "deadline_misses");
        assert_eq!(meta(&spans[0], "ticks"), "3");
        assert_eq!((meta(&spans[0], "first_tick"), meta(&spans[0], "last_tick")), ("4".into(), "5".into()));
        assert_eq!(meta(&spans[1], "kind"), "failsafe");
        let mut end = Vec::new();
        ev.observe(&truth(7, FLAG_FAILSAFE, 3), 0.007, &mut end);
        ev.finish(&mut end);
        assert_eq!(end.iter().filter(|m| m.topic == Topic::Events).count(), 1);
    }

    #[test]
    fn latency_leaves_out_what_the_sink_does_not_know() {
        let tr = truth(3, FLAG_HELD, 1);
        let timing = TickTiming {
            publish_jitter_us: Some(2.5),
            budget_us: 500.0,
            misses: 1,
            window_ticks: 4,
            ..Default::default()
        };
        let v: Value = serde_json::from_slice(&latency_json(&tr, 0.003, &timing)).unwrap();
        assert_eq!(v["publish_jitter_us"], 2.5);
        assert!(v.get("round_trip_us").is_none());
        assert_eq!(v["missed"], true);
        assert_eq!(v["window_ticks"], 4);
    }
}
