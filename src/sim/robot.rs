//! The simulated body of PATRICK: twenty SMA springs (thermal model in
//! [`super::sma`]), five silicone limbs that bend by their springs' contractions,
//! tip contact with the floor, and the quasi-static body motion the stance tips
//! produce through friction, with water drag, rotation drift, per-limb strength
//! variation, process noise and the tank walls.
//!
//! It owns the physical state and its random numbers; it must not know about the
//! wire protocol or safety rules: it is told each step which MOSFETs conduct (the
//! onboard logic's gates, by [`super::device`]) and nothing else.
//!
//! # Geometry and roles
//!
//! Limb `k` is rooted on the hub rim (radius `hub_radius_m`) and points along
//! `theta + 90 deg - 72 deg * k` in the world (limb 0 along +Y at `theta = 0`;
//! numbered clockwise, so that leading limb `k` moves the robot along
//! `theta + phi_k` of the paper). Its springs (protocol index `4 k + role`, see
//! [`crate::primitives::Role`]): `lift` (dorsal) raises the tip, `press` (ventral)
//! pushes it onto the floor, `ccw`/`cw` (flanks) bend the limb in the plane so the
//! tip sweeps counter-clockwise / clockwise. Each limb is a constant-curvature arc
//! of length `limb_length_m`; its in-plane bend angle and its vertical bend follow
//! the spring contractions (times the limb's strength) with a first-order lag.
//!
//! # Contact and body motion
//!
//! A tip touches the floor unless lifted; its normal force is a small resting
//! share of the near-neutral apparent weight plus what the press spring adds (the
//! floor stops the tip, the bent limb loads it). The hub rests on the floor with
//! most of the apparent weight. Motion is quasi-static: at each step the body's
//! velocity `(V, omega)` minimises the total frictional dissipation
//! `sum_i mu_i N_i |v_i|` over all contacts (tips, hub) plus linear water drag,
//! where `v_i` is each contact's velocity over the floor (body motion plus the
//! tip's motion relative to the body). That is Coulomb friction: strongly pressed
//! tips stick and the body is pushed, lightly touching tips slide. It is solved by
//! iteratively reweighted least squares (a 3x3 system per iteration).
//!
//! # Calibration
//!
//! The thermal parameters come from the Flexinol data ([`super::sma`]); the
//! mechanical ones are plausible values for a 10 cm DragonSkin 10 limb, and two
//! were tuned so that `brittlestar characterize --repeats 20` (sustained, the
//! paper's procedure) gives the paper's per-iteration numbers for seeds 1..5
//! (overall mean 2.25-2.47 cm, 2.58 s per iteration with the cooling wait,
//! direction within 10 deg; from rest ~6-11 % more): `sweep_gain_rad` (0.71 rad
//! of in-plane bend at full contraction; it sets the stride; 0.65 before the
//! faster cooling of [`super::sma`], when it was tuned on primitives from rest) and `limb_strength_spread` (0.12, clamped to 0.78..1.22,
//! which sets how much the five primitives differ, the paper's Fig. 4B). The
//! trial-to-trial spread (~0.45 cm std) comes from the floor's friction
//! variation, the pack voltage wander and the velocity noise.
//!
//! # Faults
//!
//! A weak limb (strength 0.3, `sim-bench --scenario weak-limb`) bends 30 % as far
//! and presses its tip 30 % as hard, so its tip mostly slides; a dead spring
//! conducts nothing. Nothing else changes: the body motion stays the friction
//! balance of all contacts above, so a primitive changes by what that limb
//! contributed to it, in length, direction and rotation. Measured (chained
//! means, seeds 11-13, `cargo test --release --lib sim_bench::fault_measurement
//! -- --ignored --nocapture`), against 2.1-2.4 cm on the healthy robot: a weak
//! limb beside the leader (its +-1 neighbours, which carry most of the thrust:
//! cos 18 deg of each stroke against cos 54 deg for the +-2 ones) leaves the
//! primitive at 43-64 % of its length, turned by up to 9 deg and rotating the
//! body by up to 9 deg; as a +-2 limb at 77-100 %, turned by up to 7 deg; as the
//! leader it changes nothing. A sum of the four strokes' thrust vectors would
//! give 85-89 % and 5-12 deg: the direction changes by that share, the length
//! more, since the remaining tips no longer balance and partly slide. A dead
//! spring of limb 1: press, its two +-1 primitives at 28 and 59 % (the +-2 ones
//! 90 %); a flank, the two primitives whose stance sweeps with it at 54-73 %;
//! lift, 81-91 %.
//!
//! What planning can gain over greedy on such a robot is bounded by the bench's
//! oracle, which plans with every primitive's true effect on that faulty robot
//! in every sequence context (measured on a clone with its noise held at its
//! mean, [`RobotSim::set_noise_at_mean`]). `sim-bench --episodes 200 --seed 1
//! --scenario S` (release), median time to goal, greedy / learned / oracle:
//! weak-limb 50.9 / 52.3 / 50.3 s (oracle/greedy 0.988, learned/oracle 1.039);
//! dead-sma 51.0 / 50.8 / 50.6 s (0.991, 1.004); success 1.00 for all three,
//! greedy included. Even knowing the truth, planning over these five primitives
//! saves about 1 % against greedy's nominal choice, so the 0.80x greedy is
//! out of reach: the bound is the oracle's ratio. The reason is the geometry: a
//! goal bearing lies between two primitives 72 deg apart, greedy's closed loop
//! already alternates between those two, and a faulty primitive changes by its
//! one limb's share. A primitive cut to 43 % and turned by 9 deg still gains
//! 0.43 * cos 9 = 0.42 of a stride along its own bearing, while its neighbour
//! gains cos 72 = 0.31 there; off its bearing the neighbour takes over, as it
//! does for greedy, which replans after every step and sees the shortfall as
//! distance still to go. The oracle's search over sequences of the five true
//! strides finds none that covers the ground in 20 % fewer steps or seconds,
//! which is what 0.80x would need.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod params;
pub use params::{RobotParams, MAX_LIMB_STRENGTH};

use super::drive::DriveMeter;
use super::scene::{LimbShape, SceneSnapshot, LIMBS};
use super::sma::SmaWire;
use crate::geometry::{wrap_angle, Pose2, Rect, Vec2};

/// Springs per limb and in all.
pub const SPRINGS_PER_LIMB: usize = 4;
pub const SPRINGS: usize = LIMBS * SPRINGS_PER_LIMB;

/// Unit vector of each limb in the body frame: limb `k` at `90 - 72 k` degrees
/// (cos, sin of 90, 18, -54, -126, -198 degrees).
const LIMB_DIRS: [Vec2; LIMBS] = [
    Vec2::new(0.0, 1.0),
    Vec2::new(0.951_056_516_295_153_6, 0.309_016_994_374_947_45),
    Vec2::new(0.587_785_252_292_473_2, -0.809_016_994_374_947_5),
    Vec2::new(-0.587_785_252_292_473, -0.809_016_994_374_947_5),
    Vec2::new(-0.951_056_516_295_153_5, 0.309_016_994_374_947_3),
];

const LIFT: usize = 0;
const PRESS: usize = 1;
const CCW: usize = 2;
const CW: usize = 3;

/// One limb's bend state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Limb {
    /// In-plane bend angle (rad, + = tip counter-clockwise).
    sweep_rad: f64,
    /// Vertical bend (rad, + = tip pressed down, - = lifted).
    vertical_rad: f64,
    /// Friction coefficient under the tip since its last touchdown.
    mu: f64,
    in_contact: bool,
}

/// The simulated robot body in the tank.
#[derive(Debug, Clone)]
pub struct RobotSim {
    params: RobotParams,
    floor: Rect,
    pose: Pose2,
    t_s: f64,
    wires: [SmaWire; SPRINGS],
    /// Per spring: resistance factor and stroke factor (manufacturing).
    wire_resistance: [f64; SPRINGS],
    wire_stroke: [f64; SPRINGS],
    limbs: [Limb; LIMBS],
    strength: [f64; LIMBS],
    drift_bias_rad_per_m: f64,
    hub_mu: f64,
    hub_mu_travel_m: f64,
    supply_offset_v: f64,
    rng: ChaCha8Rng,
    last_currents: [f64; SPRINGS],
    /// Body velocity (world) and yaw rate of the last step, before noise.
    last_twist: (Vec2, f64),
    /// Springs that conduct no current whatever their MOSFET does (a broken
    /// wire or crimp: fault scenarios).
    dead: u32,
    /// Each limb's tip in the body frame as the limbs are now (what the next
    /// step moves from; kept current wherever the limbs change).
    tips_body: [Vec2; LIMBS],
    /// Process noise held at its mean ([`RobotSim::set_noise_at_mean`]).
    noise_at_mean: bool,
    /// What the drive put through the springs since the last reset.
    drive: DriveMeter,
}

fn gauss<R: RngExt + ?Sized>(rng: &mut R) -> f64 {
    // Box-Muller; `random::<f64>()` is in [0, 1).
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

impl RobotSim {
    /// A robot at rest at `pose`, with its manufacturing variation and noise
    /// drawn from `seed`.
    pub fn new(params: RobotParams, floor: Rect, pose: Pose2, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let water = params.water_c;
        let mut s = Self {
            floor,
            pose,
            t_s: 0.0,
            wires: [SmaWire::at_rest(water); SPRINGS],
            wire_resistance: [1.0; SPRINGS],
            wire_stroke: [1.0; SPRINGS],
            limbs: [Limb::default(); LIMBS],
            strength: [1.0; LIMBS],
            drift_bias_rad_per_m: 0.0,
            hub_mu: params.friction_mu,
            hub_mu_travel_m: 0.0,
            supply_offset_v: 0.0,
            last_currents: [0.0; SPRINGS],
            last_twist: (Vec2::ZERO, 0.0),
            dead: 0,
            tips_body: [Vec2::ZERO; LIMBS],
            noise_at_mean: false,
            drive: DriveMeter::default(),
            params,
            rng: ChaCha8Rng::seed_from_u64(0),
        };
        s.draw_robot(&mut rng);
        s.rng = ChaCha8Rng::seed_from_u64(rng.random::<u64>());
        s.pose = Pose2 {
            position: s.clamp_to_tank(pose.position),
            theta_rad: wrap_angle(pose.theta_rad),
        };
        for i in 0..LIMBS {
            s.limbs[i].mu = s.draw_mu();
            s.limbs[i].in_contact = true;
        }
        s.refresh_tips();
        s
    }

    /// Recomputes the kept tip positions after the limbs changed outside `step`.
    fn refresh_tips(&mut self) {
        for k in 0..LIMBS {
            self.tips_body[k] = self.tip_in_body(k, &self.limbs[k]).0;
        }
    }

    fn draw_robot(&mut self, rng: &mut ChaCha8Rng) {
        let p = &self.params;
        let mut st = [1.0; LIMBS];
        for v in &mut st {
            *v = (1.0 + p.limb_strength_spread * gauss(rng)).clamp(0.78, 1.22);
        }
        let mean = st.iter().sum::<f64>() / LIMBS as f64;
        for v in &mut st {
            *v /= mean;
        }
        // Written-down values replace the draw, after it: the random stream (and
        // so every other draw of this seed) stays as it is.
        self.strength = p.limb_strengths.unwrap_or(st);
        for i in 0..SPRINGS {
            self.wire_resistance[i] = (1.0 + p.resistance_spread * gauss(rng)).clamp(0.9, 1.1);
            self.wire_stroke[i] = (1.0 + p.spring_spread * gauss(rng)).clamp(0.8, 1.2);
        }
        if let Some(st) = p.spring_strokes {
            self.wire_stroke = st;
        }
        if let Some(r) = p.spring_resistances {
            self.wire_resistance = r;
        }
        let drift = p.drift_rad_per_m * gauss(rng);
        self.drift_bias_rad_per_m = p.drift_bias_rad_per_m.unwrap_or(drift);
    }

    /// Draws new limb strengths and spring variation from `seed` (a different
    /// robot off the same production line); keeps the pose and thermal state.
    pub fn randomize_limb_strengths(&mut self, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_11AB);
        self.draw_robot(&mut rng);
    }

    pub fn limb_strengths(&self) -> [f64; LIMBS] {
        self.strength
    }

    /// Each spring's stroke factor (protocol index; manufacturing spread,
    /// `spring_spread`): what its contraction bends the limb by, times the limb's
    /// strength.
    pub fn spring_strokes(&self) -> [f64; SPRINGS] {
        self.wire_stroke
    }

    /// Each spring's resistance factor (protocol index; `resistance_spread`).
    pub fn spring_resistances(&self) -> [f64; SPRINGS] {
        self.wire_resistance
    }

    /// The robot's own rotation drift (rad per metre travelled).
    pub fn drift_bias_rad_per_m(&self) -> f64 {
        self.drift_bias_rad_per_m
    }

    /// Breaks spring `index` (protocol index): from now on it conducts nothing.
    pub fn kill_spring(&mut self, index: usize) {
        if index < SPRINGS {
            self.dead |= 1 << index;
        }
    }

    /// The broken springs (bit `i` = protocol index `i`).
    pub fn dead_springs(&self) -> u32 {
        self.dead
    }

    /// Holds every process-noise source at its mean from now on: the floor's
    /// friction at `friction_mu` under every tip and the hub (the mean of its
    /// log-normal spread), no velocity noise or random heading drift (the robot's
    /// own drift bias stays), the pack at its nominal voltage. The robot's
    /// manufacturing (limb strengths, springs, drift bias) and faults are
    /// untouched, and the robot becomes deterministic: one run of a primitive in
    /// a given state is its effect with the noise at its mean. For the bench's
    /// oracle, which needs each primitive's mean effect on this robot without
    /// sampling error; `false` restores the noisy robot.
    pub fn set_noise_at_mean(&mut self, at_mean: bool) {
        self.noise_at_mean = at_mean;
        if at_mean {
            self.supply_offset_v = 0.0;
            self.hub_mu = self.params.friction_mu;
            for l in &mut self.limbs {
                l.mu = self.params.friction_mu;
            }
        }
    }

    pub fn set_limb_strengths(&mut self, strengths: [f64; LIMBS]) {
        self.strength = strengths;
    }

    pub fn params(&self) -> &RobotParams {
        &self.params
    }

    pub fn pose(&self) -> Pose2 {
        self.pose
    }

    /// Puts the robot down at `pose` (clamped inside the walls) at rest: springs
    /// at water temperature, limbs straight and in contact, no motion. Its
    /// manufacturing variation stays; with `noise_seed` its noise stream starts
    /// again from that seed, so trials started this way repeat.
    pub fn place_at_rest(&mut self, pose: Pose2, noise_seed: Option<u64>) {
        if let Some(seed) = noise_seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        self.wires = [SmaWire::at_rest(self.params.water_c); SPRINGS];
        self.last_currents = [0.0; SPRINGS];
        self.last_twist = (Vec2::ZERO, 0.0);
        self.hub_mu = self.params.friction_mu;
        self.hub_mu_travel_m = 0.0;
        for i in 0..LIMBS {
            self.limbs[i] = Limb::default();
            self.limbs[i].mu = self.draw_mu();
            self.limbs[i].in_contact = true;
        }
        self.refresh_tips();
        self.set_pose(pose);
    }

    /// Places the robot (clamped inside the walls).
    pub fn set_pose(&mut self, pose: Pose2) {
        self.pose = Pose2 {
            position: self.clamp_to_tank(pose.position),
            theta_rad: wrap_angle(pose.theta_rad),
        };
    }

    pub fn time_s(&self) -> f64 {
        self.t_s
    }

    pub fn wire(&self, index: usize) -> Option<&SmaWire> {
        self.wires.get(index)
    }

    /// Current through each spring during the last step (A).
    pub fn currents_a(&self) -> [f64; SPRINGS] {
        self.last_currents
    }

    /// The drive's sums and peaks since the robot was made or
    /// [`RobotSim::reset_drive_meter`] last ran.
    pub fn drive_meter(&self) -> &DriveMeter {
        &self.drive
    }

    /// Starts the drive's sums and peaks again from now.
    pub fn reset_drive_meter(&mut self) {
        self.drive = DriveMeter::default();
    }

    /// Whether every spring is relaxed and near water temperature.
    pub fn is_at_rest(&self) -> bool {
        self.wires
            .iter()
            .all(|w| w.austenite == 0.0 && w.temperature_c < self.params.water_c + 15.0)
            && self
                .limbs
                .iter()
                .all(|l| l.sweep_rad.abs() < 1e-3 && l.vertical_rad.abs() < 1e-3)
    }

    fn draw_mu(&mut self) -> f64 {
        if self.noise_at_mean {
            return self.params.friction_mu;
        }
        let s = self.params.friction_spread;
        self.params.friction_mu * (s * gauss(&mut self.rng) - 0.5 * s * s).exp()
    }

    fn clamp_to_tank(&self, p: Vec2) -> Vec2 {
        let c = self.params.wall_clearance_m;
        let lo = Vec2::new(self.floor.min.x + c, self.floor.min.y + c);
        let hi = Vec2::new(self.floor.max.x - c, self.floor.max.y - c);
        let mid = Vec2::new(0.5 * (lo.x + hi.x), 0.5 * (lo.y + hi.y));
        Vec2::new(
            if lo.x <= hi.x {
                p.x.clamp(lo.x, hi.x)
            } else {
                mid.x
            },
            if lo.y <= hi.y {
                p.y.clamp(lo.y, hi.y)
            } else {
                mid.y
            },
        )
    }

    /// Limb `k`'s direction in the body frame (rad).
    pub fn limb_angle_rad(k: usize) -> f64 {
        (90.0 - 72.0 * k as f64).to_radians()
    }

    /// Tip of limb `k` in the body frame, and its height above the floor.
    fn tip_in_body(&self, k: usize, limb: &Limb) -> (Vec2, f64) {
        let p = &self.params;
        let (along, side) = arc(p.limb_length_m, limb.sweep_rad);
        // A lifted limb arcs upward: its reach shrinks and the tip rises. A pressed
        // limb is stopped by the floor: it loads the tip instead of moving it.
        let up = (-limb.vertical_rad).max(0.0);
        let (reach, height) = if up > 1e-9 {
            (up.sin() / up, (1.0 - up.cos()) / up)
        } else {
            (1.0, 0.0)
        };
        let u = LIMB_DIRS[k % LIMBS];
        let (x, y) = (along * reach, side * reach);
        (
            Vec2::new(
                u.x * (p.hub_radius_m + x) - u.y * y,
                u.y * (p.hub_radius_m + x) + u.x * y,
            ),
            height * p.limb_length_m,
        )
    }

    /// Normal force at limb `k`'s tip (N); 0 when lifted off the floor.
    fn tip_normal(&self, limb: &Limb) -> f64 {
        let p = &self.params;
        (p.tip_rest_normal_n + p.press_stiffness_n_per_rad * limb.vertical_rad).max(0.0)
    }

    /// Advances the robot by `dt_s` with the springs in `on` (bit `i` = protocol
    /// index `i`) conducting. Only these bits can put energy into the robot.
    pub fn step(&mut self, dt_s: f64, on: u32) {
        let p = self.params.clone();
        // Pack voltage: slow Ornstein-Uhlenbeck wander around the nominal value.
        let tau_v = 5.0;
        if !self.noise_at_mean {
            self.supply_offset_v += -self.supply_offset_v * dt_s / tau_v
                + p.supply_noise_v * (2.0 * dt_s / tau_v).sqrt() * gauss(&mut self.rng);
        }
        // Electrical: the springs in parallel on the pack.
        let mut conductance = [0.0; SPRINGS];
        let mut g_total = 0.0;
        for (i, g) in conductance.iter_mut().enumerate() {
            if on & !self.dead & (1 << i) != 0 {
                let r = p.sma.resistance_ohm(self.wires[i].austenite) * self.wire_resistance[i]
                    + p.series_resistance_ohm;
                *g = 1.0 / r;
                g_total += *g;
            }
        }
        let v_open = (p.supply_v + self.supply_offset_v).max(0.0);
        let v_bus = v_open / (1.0 + p.pack_resistance_ohm * g_total);
        for (i, g) in conductance.iter().enumerate() {
            let current = v_bus * g;
            self.last_currents[i] = current;
            let w = &self.wires[i];
            if current == 0.0 && w.austenite == 0.0 && w.temperature_c - p.water_c < 1e-3 {
                // Off and at water temperature: nothing changes (fast path).
                continue;
            }
            // Heating uses the wire's own resistance share of the series circuit:
            // `step` computes I^2 R from the wire's R, scaled by its factor.
            let eff_current = current * self.wire_resistance[i].sqrt();
            self.wires[i].step(&p.sma, dt_s, eff_current, p.water_c);
        }
        let temperatures = std::array::from_fn(|i| self.wires[i].temperature_c);
        self.drive
            .step(dt_s, &self.last_currents, &temperatures, v_open);

        // Limbs follow their springs.
        // The tips where the last step left them (kept, not recomputed).
        let old_tips = self.tips_body;
        let alpha = 1.0 - (-dt_s / p.limb_tau_s).exp();
        for k in 0..LIMBS {
            let c = |role: usize| {
                let i = k * SPRINGS_PER_LIMB + role;
                self.wires[i].contraction() * self.wire_stroke[i]
            };
            let s = self.strength[k];
            let sweep_target = s * p.sweep_gain_rad * (c(CCW) - c(CW));
            let vertical_target = s * (p.press_gain_rad * c(PRESS) - p.lift_gain_rad * c(LIFT));
            let was = self.limbs[k].in_contact;
            let limb = &mut self.limbs[k];
            limb.sweep_rad += alpha * (sweep_target - limb.sweep_rad);
            limb.vertical_rad += alpha * (vertical_target - limb.vertical_rad);
            let n = self.tip_normal(&self.limbs[k]);
            let touching = n > 0.0;
            if touching && !was {
                self.limbs[k].mu = self.draw_mu();
            }
            self.limbs[k].in_contact = touching;
        }

        // Quasi-static body motion: contacts (tip positions relative to the body
        // centre in world axes, tip velocity relative to the body, friction weight).
        let rot = self.pose.theta_rad;
        // At most five tips and three hub patches: a fixed array, no allocation.
        let mut contact_buf = [(Vec2::ZERO, Vec2::ZERO, 0.0f64); LIMBS + 3];
        let mut n_contacts = 0;
        let mut new_tips = [Vec2::ZERO; LIMBS];
        // Body to world axes, the heading's sine and cosine taken once per step
        // (what `Vec2::rotated` computes per call).
        let (sin_r, cos_r) = rot.sin_cos();
        let turn = |v: Vec2| Vec2::new(cos_r * v.x + -sin_r * v.y, sin_r * v.x + cos_r * v.y);
        for (k, old_tip) in old_tips.iter().enumerate() {
            let limb = self.limbs[k];
            let tip = self.tip_in_body(k, &limb).0;
            new_tips[k] = tip;
            let n = self.tip_normal(&limb);
            if n <= 0.0 {
                continue;
            }
            let rel_v = (tip - *old_tip) * (1.0 / dt_s.max(1e-9));
            contact_buf[n_contacts] = (turn(tip), turn(rel_v), limb.mu * n);
            n_contacts += 1;
        }
        self.tips_body = new_tips;
        // The hub: three patches on a ring, sharing its apparent weight.
        for j in 0..3 {
            let a = rot + j as f64 * 2.0 * std::f64::consts::PI / 3.0;
            let r = Vec2::from_angle(a) * (0.6 * p.hub_radius_m);
            contact_buf[n_contacts] = (r, Vec2::ZERO, self.hub_mu * p.hub_normal_n / 3.0);
            n_contacts += 1;
        }
        let contacts = &contact_buf[..n_contacts];
        // Warm start from the last step's motion (in world axes), then anneal the
        // regularisation of the Coulomb cone from 1 cm/s down to 20 um/s: each
        // pass is a weighted least-squares solve with weights mu N / |slip|.
        let (mut v, mut w) = self.last_twist;
        // Nothing moves relative to the body: the body stays put (fast path).
        let driven = contacts.iter().any(|c| fast_norm(c.1) > 1e-9);
        const EPS: [f64; 8] = [1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 4e-5, 2e-5, 2e-5];
        let passes: &[f64] = if driven { &EPS } else { &[] };
        if !driven {
            v = Vec2::ZERO;
            w = 0.0;
        }
        for &eps in passes {
            let mut a = [[0.0f64; 3]; 3];
            let mut b = [0.0f64; 3];
            a[0][0] += p.drag_n_s_per_m;
            a[1][1] += p.drag_n_s_per_m;
            a[2][2] += p.rot_drag_n_m_s;
            for &(r, u, f) in contacts {
                let slip = Vec2::new(v.x - w * r.y + u.x, v.y + w * r.x + u.y);
                let c = f / fast_norm(slip).max(eps);
                let j = [[1.0, 0.0, -r.y], [0.0, 1.0, r.x]];
                for row in 0..3 {
                    for col in 0..3 {
                        a[row][col] += c * (j[0][row] * j[0][col] + j[1][row] * j[1][col]);
                    }
                    b[row] -= c * (j[0][row] * u.x + j[1][row] * u.y);
                }
            }
            match solve3(a, b) {
                Some(x) => {
                    let change = (x[0] - v.x).abs() + (x[1] - v.y).abs() + (x[2] - w).abs() * 0.1;
                    v = Vec2::new(x[0], x[1]);
                    w = x[2];
                    // Converged well below the final cone width: stop early.
                    if eps <= 1e-4 && change < 1e-7 {
                        break;
                    }
                }
                None => break,
            }
        }
        self.last_twist = (v, w);
        let speed = v.norm();
        if speed > 0.0 && self.noise_at_mean {
            w += speed * self.drift_bias_rad_per_m;
        } else if speed > 0.0 {
            let nv =
                Vec2::new(gauss(&mut self.rng), gauss(&mut self.rng)) * (p.velocity_noise * speed);
            v = v + nv;
            w += speed * self.drift_bias_rad_per_m
                + speed * p.drift_rad_per_m * 0.5 * gauss(&mut self.rng);
        }
        let new_pos = self.pose.position + v * dt_s;
        self.hub_mu_travel_m += (v * dt_s).norm();
        if self.hub_mu_travel_m > 0.01 {
            self.hub_mu_travel_m = 0.0;
            self.hub_mu = self.draw_mu();
        }
        self.pose = Pose2 {
            position: self.clamp_to_tank(new_pos),
            theta_rad: wrap_angle(self.pose.theta_rad + w * dt_s),
        };
        self.t_s += dt_s;
    }

    /// What the camera sees now.
    pub fn snapshot(&self) -> SceneSnapshot {
        let p = &self.params;
        let limbs = (0..LIMBS)
            .map(|k| {
                let limb = &self.limbs[k];
                let n = 8;
                let dir = Self::limb_angle_rad(k);
                let root = Vec2::from_angle(dir) * p.hub_radius_m;
                let up = (-limb.vertical_rad).max(0.0);
                let mut centerline = Vec::with_capacity(n + 1);
                let mut heights = Vec::with_capacity(n + 1);
                for i in 0..=n {
                    let s = p.limb_length_m * i as f64 / n as f64;
                    let frac = s / p.limb_length_m;
                    let (along, side) = arc(s, limb.sweep_rad * frac);
                    let (reach, h) = if up > 1e-9 {
                        let a = up * frac;
                        if a > 1e-9 {
                            (a.sin() / a, s * (1.0 - a.cos()) / a)
                        } else {
                            (1.0, 0.0)
                        }
                    } else {
                        (1.0, 0.0)
                    };
                    centerline.push(root + Vec2::new(along * reach, side * reach).rotated(dir));
                    heights.push(0.004 + h);
                }
                LimbShape {
                    centerline_in_body: centerline,
                    height_m: heights,
                    half_width_m: p.limb_half_width_m,
                }
            })
            .collect();
        SceneSnapshot {
            t_s: self.t_s,
            robot_in_world: self.pose,
            hub_radius_m: p.hub_radius_m,
            limbs,
            goal_in_world: None,
            occluders: Vec::new(),
        }
    }

    /// Tip positions in the body frame and whether each touches the floor.
    pub fn tips_in_body(&self) -> [(Vec2, bool); LIMBS] {
        let mut out = [(Vec2::ZERO, false); LIMBS];
        for (k, o) in out.iter_mut().enumerate() {
            let limb = &self.limbs[k];
            *o = (self.tip_in_body(k, limb).0, self.tip_normal(limb) > 0.0);
        }
        out
    }
}

/// `|v|` as `sqrt(x^2 + y^2)`: the step's hot loop calls it for every contact in
/// every pass, and libm's overflow-safe `hypot` cost ~14 % of the whole physics
/// (the values here are metres per second, far from overflow; the two differ in
/// the last bit at most).
#[inline]
fn fast_norm(v: Vec2) -> f64 {
    (v.x * v.x + v.y * v.y).sqrt()
}

/// End point of a constant-curvature arc of length `len` turning by `angle`:
/// (along the start direction, to its left).
fn arc(len: f64, angle: f64) -> (f64, f64) {
    if angle.abs() < 1e-6 {
        (len, 0.5 * len * angle)
    } else {
        (len * angle.sin() / angle, len * (1.0 - angle.cos()) / angle)
    }
}

/// Solves a 3x3 linear system (nalgebra's LU with partial pivoting); `None` if
/// singular or not finite.
fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let m = nalgebra::Matrix3::from_fn(|r, c| a[r][c]);
    let x = m.lu().solve(&nalgebra::Vector3::from(b))?;
    x.iter().all(|v| v.is_finite()).then(|| [x[0], x[1], x[2]])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tank() -> Rect {
        crate::tank::TankConfig::default().floor()
    }

    fn run(robot: &mut RobotSim, secs: f64, on: u32) {
        for _ in 0..(secs / 0.002).round() as usize {
            robot.step(0.002, on);
        }
    }

    #[test]
    fn written_down_spring_strokes_replace_the_draw_and_nothing_else() {
        let drawn = RobotSim::new(RobotParams::default(), tank(), Pose2::default(), 11);
        let mut st = [1.0; SPRINGS];
        st[4 * 3 + PRESS] = 1.08;
        st[4 * 2 + CCW] = 0.9;
        let p = RobotParams {
            spring_strokes: Some(st),
            ..RobotParams::default()
        };
        let written = RobotSim::new(p, tank(), Pose2::default(), 11);
        assert_eq!(written.spring_strokes(), st);
        assert_ne!(drawn.spring_strokes(), st);
        // The seed's other draws are the same robot's.
        assert_eq!(written.limb_strengths(), drawn.limb_strengths());
        assert_eq!(written.drift_bias_rad_per_m(), drawn.drift_bias_rad_per_m());
        let bad = RobotParams {
            spring_strokes: Some([0.0; SPRINGS]),
            ..RobotParams::default()
        };
        let e = bad.validate().unwrap_err();
        assert!(e.contains("sim.robot.spring_strokes[0]"), "{e}");
        let mut res = [1.0; SPRINGS];
        res[5] = 1.04;
        let p = RobotParams {
            spring_resistances: Some(res),
            ..RobotParams::default()
        };
        assert_eq!(
            RobotSim::new(p, tank(), Pose2::default(), 11).spring_resistances(),
            res
        );
    }

    #[test]
    fn no_current_no_motion() {
        let mut r = RobotSim::new(RobotParams::default(), tank(), Pose2::new(0.0, 0.0, 0.3), 7);
        run(&mut r, 20.0, 0);
        assert_eq!(r.pose(), Pose2::new(0.0, 0.0, 0.3));
        assert!(r.is_at_rest());
    }

    #[test]
    fn a_stance_stroke_pushes_the_body_toward_the_leader() {
        // Limbs 1 (at 18 deg) and 4 (at 162 deg) press and sweep away from limb 0
        // (cw and ccw): their anchored tips push the body along +Y (limb 0).
        let mut r = RobotSim::new(
            RobotParams {
                velocity_noise: 0.0,
                drift_rad_per_m: 0.0,
                limb_strength_spread: 0.0,
                spring_spread: 0.0,
                ..RobotParams::default()
            },
            tank(),
            Pose2::default(),
            1,
        );
        let press = (1 << (4 + PRESS)) | (1 << (16 + PRESS));
        let back = (1 << (4 + CW)) | (1 << (16 + CCW));
        let lift = (1 << (4 + LIFT)) | (1 << (16 + LIFT));
        let fore = (1 << (4 + CCW)) | (1 << (16 + CW));
        run(&mut r, 0.9, press | back);
        let d = r.pose().position;
        assert!(d.norm() > 0.01, "{d:?}");
        let dir = d.angle().to_degrees();
        assert!((dir - 90.0).abs() < 10.0, "{dir}");
        assert!(r.pose().theta_deg().abs() < 3.0, "{:?}", r.pose());
        // Unload and lift the tips while the sweep holds, swing them forward, then
        // let go: the lifted or lightly touching tips slide back and the body keeps
        // most of the stroke.
        run(&mut r, 0.4, lift | back);
        run(&mut r, 0.7, lift | fore);
        eprintln!("after swing {:?}", r.pose());
        run(&mut r, 3.0, 0);
        assert!(r.pose().position.y > 0.7 * d.y, "{:?} vs {d:?}", r.pose());
    }

    /// With the noise held at its mean the robot is deterministic (two noise
    /// streams give the same gait), and it is the same robot (its drift bias
    /// and strengths kept); with the noise on, the streams differ.
    #[test]
    fn noise_at_mean_makes_the_gait_deterministic() {
        let stroke = |at_mean: bool, noise_seed: u64| {
            let mut r = RobotSim::new(RobotParams::default(), tank(), Pose2::default(), 4);
            r.set_limb_strengths([1.0, 1.0, 0.3, 1.0, 1.0]);
            r.set_noise_at_mean(at_mean);
            r.place_at_rest(Pose2::default(), Some(noise_seed));
            let press = (1 << (4 + PRESS)) | (1 << (16 + PRESS));
            let back = (1 << (4 + CW)) | (1 << (16 + CCW));
            run(&mut r, 0.9, press | back);
            (r.pose(), r.limb_strengths())
        };
        let (a, sa) = stroke(true, 1);
        let (b, sb) = stroke(true, 2);
        assert_eq!(a, b);
        assert_eq!(sa, sb);
        assert_eq!(sa[2], 0.3);
        assert!(a.position.norm() > 0.005, "{a:?}");
        let (c, _) = stroke(false, 1);
        let (d, _) = stroke(false, 2);
        assert_ne!(c, d);
        // The mean robot is near the noisy one, not another robot.
        assert!(
            (a.position - c.position).norm() < 0.5 * a.position.norm(),
            "{a:?} {c:?}"
        );
    }

    /// Written-down strengths and drift replace the seed's draw and nothing else:
    /// the springs' variation and the noise stream of the seed are the same, so
    /// writing down the drawn values gives the very same robot, step for step.
    #[test]
    fn explicit_strengths_replace_the_draw_and_nothing_else() {
        let drawn = RobotSim::new(RobotParams::default(), tank(), Pose2::default(), 9);
        let written = RobotParams {
            limb_strengths: Some(drawn.limb_strengths()),
            drift_bias_rad_per_m: Some(drawn.drift_bias_rad_per_m()),
            ..RobotParams::default()
        };
        let mut a = drawn.clone();
        let mut b = RobotSim::new(written, tank(), Pose2::default(), 9);
        let press = (1 << (4 + PRESS)) | (1 << (16 + PRESS));
        let back = (1 << (4 + CW)) | (1 << (16 + CCW));
        run(&mut a, 0.9, press | back);
        run(&mut b, 0.9, press | back);
        assert_eq!(a.pose(), b.pose());
        assert!(a.pose().position.norm() > 0.005, "{:?}", a.pose());
        let chosen = [1.2, 0.8, 1.0, 0.5, 1.5];
        let c = RobotSim::new(
            RobotParams {
                limb_strengths: Some(chosen),
                drift_bias_rad_per_m: Some(0.05),
                ..RobotParams::default()
            },
            tank(),
            Pose2::default(),
            9,
        );
        assert_eq!(c.limb_strengths(), chosen);
        assert_eq!(c.drift_bias_rad_per_m(), 0.05);
        // Another robot of the line keeps the written-down values.
        let mut d = c.clone();
        d.randomize_limb_strengths(77);
        assert_eq!(d.limb_strengths(), chosen);
    }

    #[test]
    fn limb_directions_match_the_angles() {
        for (k, u) in LIMB_DIRS.iter().enumerate() {
            let v = Vec2::from_angle(RobotSim::limb_angle_rad(k));
            assert!((*u - v).norm() < 1e-12, "{k}");
        }
    }

    #[test]
    fn solve3_solves() {
        let a = [[2.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 4.0]];
        let x = solve3(a, [1.0, 2.0, 3.0]).unwrap();
        for r in 0..3 {
            let lhs: f64 = (0..3).map(|c| a[r][c] * x[c]).sum();
            assert!((lhs - [1.0, 2.0, 3.0][r]).abs() < 1e-12);
        }
        assert!(solve3([[0.0; 3]; 3], [1.0; 3]).is_none());
    }

    #[test]
    fn walls_stop_the_robot() {
        let mut r = RobotSim::new(
            RobotParams::default(),
            tank(),
            Pose2::new(5.0, -5.0, 0.0),
            3,
        );
        r.set_pose(Pose2::new(5.0, -5.0, 0.0));
        let p = r.pose().position;
        assert!(tank().contains(p));
        assert!((p.x - (0.5 - 0.10)).abs() < 1e-12 && (p.y + 0.3 - 0.10).abs() < 1e-12);
    }
}
