//! Control allocation (PX4's mixer for a quad X) and the motor model.

use crate::config::VehicleParams;

/// Body position (x forward, y right) and spin (+1 CCW seen from above, −1 CW) of each rotor,
/// in PX4's quad X order, as multiples of the arm lengths.
pub(crate) const ROTOR_LAYOUT: [(f64, f64, f64); 4] = [
    (1.0, 1.0, 1.0),   // 0 front right, CCW
    (-1.0, -1.0, 1.0), // 1 rear left, CCW
    (1.0, -1.0, -1.0), // 2 front left, CW
    (-1.0, 1.0, -1.0), // 3 rear right, CW
];

/// The result of one allocation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Allocation {
    /// Thrust of each rotor as a fraction of its maximum, in 0..=1.
    pub rotor_thrust_frac: [f64; 4],
    /// The axis (roll, pitch, yaw) got less than it asked for in the positive direction.
    pub saturated_positive: [bool; 3],
    /// The axis got less than it asked for in the negative direction.
    pub saturated_negative: [bool; 3],
}

/// PX4's control allocation for a quad X: the pseudo-inverse of the rotors' effectiveness,
/// normalised as PX4's `ControlAllocationPseudoInverse` does (roll and pitch columns scaled to
/// ±1/√2 per motor for a square X, yaw to ±1, thrust to 1), then PX4's sequential
/// desaturation with airmode off (`mixAirmodeDisabled`): thrust may only be reduced,
/// roll and pitch are desaturated next, and yaw is mixed last with the lowest priority.
///
/// In physical units a normalised roll command of 1 is a torque of
/// `4 · arm_y · (1/√2) · T_max` (4.69 N·m for the F450): the rate controller's normalised
/// output is scaled by the torque the rotors can produce, as PX4 on the real airframe does.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Mixer {
    roll: [f64; 4],
    pitch: [f64; 4],
    yaw: [f64; 4],
}

impl Mixer {
    pub fn new(v: &VehicleParams) -> Self {
        let (lx, ly) = (v.rotor_arm_x_m, v.rotor_arm_y_m);
        // Pseudo-inverse entries are ∓1/(4·ly), ±1/(4·lx), ±1/(4·km), 1/4; PX4 scales roll and
        // pitch by the same factor sqrt(|col|² / (n/2)) (the larger of the two), yaw by its max.
        let roll_scale = 2f64.sqrt() / (4.0 * ly);
        let pitch_scale = 2f64.sqrt() / (4.0 * lx);
        let rp_scale = roll_scale.max(pitch_scale);
        let mut roll = [0.0; 4];
        let mut pitch = [0.0; 4];
        let mut yaw = [0.0; 4];
        for (i, &(sx, sy, spin)) in ROTOR_LAYOUT.iter().enumerate() {
            // More thrust on the left (y < 0) rolls right (+roll in FRD); more in front
            // pitches up (+pitch); more on the CCW rotors yaws clockwise (+yaw).
            roll[i] = -sy / (4.0 * ly) / rp_scale;
            pitch[i] = sx / (4.0 * lx) / rp_scale;
            yaw[i] = spin;
        }
        Self { roll, pitch, yaw }
    }

    /// Allocates normalised torques `[roll, pitch, yaw]` and collective thrust (fraction of
    /// the maximum) to the four rotors.
    pub fn allocate(&self, torque: [f64; 3], thrust: f64) -> Allocation {
        const THRUST: [f64; 4] = [1.0; 4];
        let mut sp = [0.0; 4];
        for (i, s) in sp.iter_mut().enumerate() {
            *s = torque[0] * self.roll[i] + torque[1] * self.pitch[i] + thrust;
        }
        desaturate(&mut sp, &THRUST, true, 1.0);
        desaturate(&mut sp, &self.roll, false, 1.0);
        desaturate(&mut sp, &self.pitch, false, 1.0);
        // Yaw last, allowed to push 15 % above the top to keep some yaw authority at full
        // thrust, then thrust is reduced to make room.
        for (s, y) in sp.iter_mut().zip(self.yaw) {
            *s += torque[2] * y;
        }
        desaturate(&mut sp, &self.yaw, false, 1.15);
        desaturate(&mut sp, &THRUST, true, 1.0);
        let mut out = [0.0; 4];
        for (o, s) in out.iter_mut().zip(sp) {
            *o = s.clamp(0.0, 1.0);
        }
        let achieved = [
            project(&out, &self.roll),
            project(&out, &self.pitch),
            project(&out, &self.yaw),
        ];
        let mut saturated_positive = [false; 3];
        let mut saturated_negative = [false; 3];
        for k in 0..3 {
            let unallocated = torque[k] - achieved[k];
            saturated_positive[k] = unallocated > 1e-6;
            saturated_negative[k] = unallocated < -1e-6;
        }
        Allocation {
            rotor_thrust_frac: out,
            saturated_positive,
            saturated_negative,
        }
    }
}

/// The component of `u` along the mix column `col` (the columns are orthogonal for an X).
fn project(u: &[f64; 4], col: &[f64; 4]) -> f64 {
    let num: f64 = u.iter().zip(col).map(|(a, b)| a * b).sum();
    let den: f64 = col.iter().map(|b| b * b).sum();
    if den > 0.0 { num / den } else { 0.0 }
}

/// PX4's `computeDesaturationGain`: the multiple of `d` that brings `sp` back into
/// `[0, max]` as far as possible.
fn desaturation_gain(d: &[f64; 4], sp: &[f64; 4], max: f64) -> f64 {
    let (mut k_min, mut k_max) = (0.0f64, 0.0f64);
    for (&di, &s) in d.iter().zip(sp) {
        if di.abs() < f64::EPSILON {
            continue;
        }
        if s < 0.0 {
            let k = (0.0 - s) / di;
            k_min = k_min.min(k);
            k_max = k_max.max(k);
        }
        if s > max {
            let k = (max - s) / di;
            k_min = k_min.min(k);
            k_max = k_max.max(k);
        }
    }
    k_min + k_max
}

/// PX4's `desaturateActuators`; `reduce_only` for the thrust column (thrust is never raised
/// to unsaturate a motor: airmode off).
fn desaturate(sp: &mut [f64; 4], d: &[f64; 4], reduce_only: bool, max: f64) {
    let gain = desaturation_gain(d, sp, max);
    if reduce_only && gain > 0.0 {
        return;
    }
    for (s, di) in sp.iter_mut().zip(d) {
        *s += gain * di;
    }
    let gain = 0.5 * desaturation_gain(d, sp, max);
    for (s, di) in sp.iter_mut().zip(d) {
        *s += gain * di;
    }
}

/// First-order motor lag with different time constants up and down, discretised exactly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct MotorLag {
    alpha_up: f64,
    alpha_down: f64,
}

impl MotorLag {
    pub fn new(v: &VehicleParams, dt_s: f64) -> Self {
        Self {
            alpha_up: -(-dt_s / v.motor_tau_up_s).exp_m1(),
            alpha_down: -(-dt_s / v.motor_tau_down_s).exp_m1(),
        }
    }

    /// The speed after one step towards `command`.
    pub fn step(&self, speed_radps: f64, command_radps: f64) -> f64 {
        let a = if command_radps > speed_radps {
            self.alpha_up
        } else {
            self.alpha_down
        };
        speed_radps + (command_radps - speed_radps) * a
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn mixer() -> Mixer {
        Mixer::new(&VehicleParams::default())
    }

    #[test]
    fn unsaturated_allocation_is_exact() {
        let m = mixer();
        let a = m.allocate([0.05, -0.03, 0.02], 0.4);
        let half = std::f64::consts::FRAC_1_SQRT_2;
        // Rotor 0 (front right, CCW): −roll, +pitch, +yaw.
        let expect0 = 0.4 - 0.05 * half - 0.03 * half + 0.02;
        assert!((a.rotor_thrust_frac[0] - expect0).abs() < 1e-12);
        assert_eq!(a.saturated_positive, [false; 3]);
        assert_eq!(a.saturated_negative, [false; 3]);
    }

    #[test]
    fn yaw_has_lowest_priority() {
        let m = mixer();
        // Full roll demand at hover thrust plus a big yaw demand: roll keeps its share.
        let a = m.allocate([0.5, 0.0, 1.0], 0.39);
        assert!(a.saturated_positive[2], "yaw should saturate: {a:?}");
        let achieved_roll = project(&a.rotor_thrust_frac, &m.roll);
        assert!((achieved_roll - 0.5).abs() < 1e-9, "{achieved_roll}");
    }

    #[test]
    fn thrust_is_never_raised_to_desaturate() {
        let m = mixer();
        let a = m.allocate([0.0, 0.0, 0.0], 0.0);
        assert_eq!(a.rotor_thrust_frac, [0.0; 4]);
        let a = m.allocate([0.3, 0.0, 0.0], 0.05);
        let total: f64 = a.rotor_thrust_frac.iter().sum();
        assert!(total <= 4.0 * 0.05 + 1e-9, "{a:?}");
    }

    #[test]
    fn motor_lag_reaches_63_percent_after_tau() {
        let v = VehicleParams::default();
        let dt = v.motor_tau_up_s / 1000.0;
        let lag = MotorLag::new(&v, dt);
        let mut w = 0.0;
        for _ in 0..1000 {
            w = lag.step(w, 100.0);
        }
        assert!((w - 100.0 * (1.0 - (-1.0f64).exp())).abs() < 1e-9, "{w}");
    }

    proptest! {
        #[test]
        fn outputs_in_range_and_torque_signs_kept(
            r in -1.0f64..1.0, p in -1.0f64..1.0, y in -1.0f64..1.0, t in 0.0f64..1.0
        ) {
            let m = mixer();
            let a = m.allocate([r, p, y], t);
            for u in a.rotor_thrust_frac {
                prop_assert!((0.0..=1.0).contains(&u));
            }
            let achieved = [
                project(&a.rotor_thrust_frac, &m.roll),
                project(&a.rotor_thrust_frac, &m.pitch),
            ];
            // Desaturation may shrink roll/pitch but never reverses them.
            for (k, want) in [r, p].into_iter().enumerate() {
                prop_assert!(achieved[k] * want >= -1e-9, "axis {} {} {}", k, want, achieved[k]);
            }
        }
    }
}
