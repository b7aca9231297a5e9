//! The simulated robot's electrical and thermal record: what the drive put through
//! each spring and what it took from the pack, accumulated step by step by
//! [`RobotSim`](super::RobotSim) between two resets. `characterize` and the
//! primitive learner quote these figures beside a gait's speed (each spring's peak
//! current, peak wire temperature and on-fraction; the pack's mean and peak
//! current, its charge and the energy it gave), so that a faster gait is never
//! quoted without its cost.
//!
//! It owns only sums and peaks; it must not change the physics it watches, and it
//! knows nothing of limbs, primitives or time other than the step it is given.

use serde::Serialize;

use super::robot::{SPRINGS, SPRINGS_PER_LIMB};
use crate::primitives::Role;

/// Sums and peaks of the drive since the last reset.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DriveMeter {
    /// Simulated time watched (s).
    pub elapsed_s: f64,
    /// Per spring: time it conducted (s).
    pub on_s: [f64; SPRINGS],
    /// Per spring: the highest current it carried (A).
    pub peak_current_a: [f64; SPRINGS],
    /// Per spring: the highest wire temperature (C).
    pub peak_temperature_c: [f64; SPRINGS],
    /// Charge drawn from the pack (C, that is A s).
    pub pack_charge_c: f64,
    /// The highest pack current (A): every conducting spring at once.
    pub pack_peak_a: f64,
    /// Energy the pack gave, at its open-circuit voltage (J): the springs' Joule
    /// heat plus the MOSFETs', the leads' and the pack's own losses.
    pub pack_energy_j: f64,
    /// Springs that conducted at once, at most.
    pub peak_simultaneous: usize,
}

impl Default for DriveMeter {
    fn default() -> Self {
        Self {
            elapsed_s: 0.0,
            on_s: [0.0; SPRINGS],
            peak_current_a: [0.0; SPRINGS],
            peak_temperature_c: [f64::NEG_INFINITY; SPRINGS],
            pack_charge_c: 0.0,
            pack_peak_a: 0.0,
            pack_energy_j: 0.0,
            peak_simultaneous: 0,
        }
    }
}

impl DriveMeter {
    /// Adds one physics step of `dt_s`: each spring's current and wire temperature
    /// after the step, and the pack's open-circuit voltage during it.
    pub fn step(
        &mut self,
        dt_s: f64,
        currents_a: &[f64; SPRINGS],
        temperatures_c: &[f64; SPRINGS],
        v_open: f64,
    ) {
        self.elapsed_s += dt_s;
        let mut pack = 0.0;
        let mut on = 0;
        for i in 0..SPRINGS {
            let current = currents_a[i];
            if current > 0.0 {
                self.on_s[i] += dt_s;
                on += 1;
            }
            pack += current;
            self.peak_current_a[i] = self.peak_current_a[i].max(current);
            self.peak_temperature_c[i] = self.peak_temperature_c[i].max(temperatures_c[i]);
        }
        self.pack_charge_c += pack * dt_s;
        self.pack_energy_j += pack * v_open * dt_s;
        self.pack_peak_a = self.pack_peak_a.max(pack);
        self.peak_simultaneous = self.peak_simultaneous.max(on);
    }

    /// The pack's mean current over the watched time (A).
    pub fn pack_mean_a(&self) -> f64 {
        if self.elapsed_s > 0.0 {
            self.pack_charge_c / self.elapsed_s
        } else {
            0.0
        }
    }

    /// The share of the watched time spring `i` conducted.
    pub fn on_fraction(&self, i: usize) -> f64 {
        match self.on_s.get(i) {
            Some(on) if self.elapsed_s > 0.0 => on / self.elapsed_s,
            _ => 0.0,
        }
    }

    /// The charge drawn, in mAh (the unit a pack is rated in).
    pub fn pack_charge_mah(&self) -> f64 {
        self.pack_charge_c / 3.6
    }
}

/// One spring's figures in a [`DriveReport`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SpringDrive {
    /// Protocol index (limb * 4 + role).
    pub index: usize,
    pub limb: usize,
    pub role: &'static str,
    pub peak_current_a: f64,
    pub peak_temperature_c: f64,
    /// Share of the watched time it conducted.
    pub on_fraction: f64,
}

/// A [`DriveMeter`] as a report quotes it, with the energy per centimetre of the
/// distance the robot travelled meanwhile.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DriveReport {
    /// Simulated time the figures cover (s).
    pub watched_s: f64,
    /// Every spring that conducted, by index.
    pub springs: Vec<SpringDrive>,
    /// The highest of any spring (A, C).
    pub peak_spring_current_a: f64,
    pub peak_temperature_c: f64,
    /// The highest on-fraction of any spring.
    pub peak_on_fraction: f64,
    pub peak_simultaneous: usize,
    pub pack_mean_a: f64,
    pub pack_peak_a: f64,
    pub pack_charge_mah: f64,
    pub pack_energy_j: f64,
    /// The distance travelled meanwhile, by the simulator's truth (cm).
    pub travelled_cm: f64,
    /// `pack_energy_j / travelled_cm` (`None` when the robot did not move).
    pub energy_j_per_cm: Option<f64>,
}

impl DriveReport {
    pub fn new(m: &DriveMeter, travelled_cm: f64) -> Self {
        let springs: Vec<SpringDrive> = (0..SPRINGS)
            .filter(|&i| m.on_s[i] > 0.0)
            .map(|i| SpringDrive {
                index: i,
                limb: i / SPRINGS_PER_LIMB,
                role: Role::from_index(i % SPRINGS_PER_LIMB).map_or("?", Role::name),
                peak_current_a: m.peak_current_a[i],
                peak_temperature_c: m.peak_temperature_c[i],
                on_fraction: m.on_fraction(i),
            })
            .collect();
        let top = |f: fn(&SpringDrive) -> f64| springs.iter().map(f).fold(0.0, f64::max);
        Self {
            watched_s: m.elapsed_s,
            peak_spring_current_a: top(|s| s.peak_current_a),
            peak_temperature_c: m
                .peak_temperature_c
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max),
            peak_on_fraction: top(|s| s.on_fraction),
            springs,
            peak_simultaneous: m.peak_simultaneous,
            pack_mean_a: m.pack_mean_a(),
            pack_peak_a: m.pack_peak_a,
            pack_charge_mah: m.pack_charge_mah(),
            pack_energy_j: m.pack_energy_j,
            travelled_cm,
            energy_j_per_cm: (travelled_cm > 0.0).then(|| m.pack_energy_j / travelled_cm),
        }
    }

    /// Two lines for a human-readable table.
    pub fn render(&self) -> String {
        format!(
            "drive: peak spring {:.2} A, peak wire {:.0} C, peak on-fraction {:.0} %, up to {} \
             springs at once\n       pack mean {:.2} A, peak {:.2} A, {:.1} mAh and {:.0} J over \
             {:.0} s; {} J per cm travelled\n",
            self.peak_spring_current_a,
            self.peak_temperature_c,
            self.peak_on_fraction * 100.0,
            self.peak_simultaneous,
            self.pack_mean_a,
            self.pack_peak_a,
            self.pack_charge_mah,
            self.pack_energy_j,
            self.watched_s,
            self.energy_j_per_cm
                .map_or("-".to_string(), |e| format!("{e:.2}")),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_and_peaks_follow_the_steps() {
        let mut m = DriveMeter::default();
        let mut i = [0.0; SPRINGS];
        let mut t = [20.0; SPRINGS];
        i[3] = 2.0;
        i[7] = 1.0;
        t[3] = 95.0;
        m.step(0.5, &i, &t, 11.0);
        i[7] = 0.0;
        t[3] = 60.0;
        m.step(0.5, &i, &t, 11.0);
        assert_eq!(m.elapsed_s, 1.0);
        assert_eq!(m.on_s[3], 1.0);
        assert_eq!(m.on_s[7], 0.5);
        assert_eq!(m.on_fraction(7), 0.5);
        assert_eq!(m.on_fraction(99), 0.0);
        assert_eq!(m.peak_current_a[3], 2.0);
        assert_eq!(m.peak_temperature_c[3], 95.0);
        assert_eq!(m.peak_temperature_c[0], 20.0);
        assert_eq!(m.pack_peak_a, 3.0);
        assert_eq!(m.peak_simultaneous, 2);
        assert!((m.pack_charge_c - 2.5).abs() < 1e-12);
        assert!((m.pack_mean_a() - 2.5).abs() < 1e-12);
        assert!((m.pack_energy_j - 27.5).abs() < 1e-12);
        assert!((m.pack_charge_mah() - 2.5 / 3.6).abs() < 1e-12);
        assert_eq!(DriveMeter::default().pack_mean_a(), 0.0);
        let r = DriveReport::new(&m, 5.0);
        assert_eq!(r.springs.len(), 2);
        assert_eq!((r.springs[0].index, r.springs[0].limb), (3, 0));
        assert_eq!(r.springs[0].role, "cw");
        assert_eq!((r.springs[1].limb, r.springs[1].role), (1, "cw"));
        assert_eq!(r.peak_spring_current_a, 2.0);
        assert_eq!(r.peak_on_fraction, 1.0);
        assert_eq!(r.energy_j_per_cm, Some(5.5));
        assert_eq!(DriveReport::new(&m, 0.0).energy_j_per_cm, None);
        assert!(r.render().contains("5.50 J per cm"), "{}", r.render());
    }
}
