//! The thesis's switching laws, as pure functions. `true` = coils on = stiffness `k`;
//! `false` = coils off = `k − Δk`.
//!
//! These are the single implementation used by the model studies (on the exact state) and by
//! the controller (on its estimates, with hysteresis and dwell added around them).

/// Which form of the residual on-off law.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(rename_all = "kebab-case")]
pub enum ResidualForm {
    /// `k` while `v·v̇ ≥ 0` (4.3): needs displacement and velocity.
    DispVel,
    /// `k` while `ẍ·ẋ ≤ 0` (6.3): needs acceleration and velocity (one integration).
    AccelVel,
    /// The inverted law (E4), `k` while `v·v̇ ≤ 0`: pumps energy in. Only for demonstrating
    /// that the instability monitor catches it.
    Inverted,
}

impl ResidualForm {
    pub fn parse(text: &str) -> Option<Self> {
        match text {
            "disp-vel" | "v-vdot" => Some(Self::DispVel),
            "accel-vel" | "a-vdot" => Some(Self::AccelVel),
            "inverted" => Some(Self::Inverted),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::DispVel => "disp-vel",
            Self::AccelVel => "accel-vel",
            Self::Inverted => "inverted",
        }
    }
}

/// Switching function of the residual law: coils on while it is `≥ 0`.
///
/// - (4.3): `v·v̇`
/// - (6.3): `−ẍ·ẋ` (on while `ẍ·ẋ ≤ 0`)
/// - (E4): `−v·v̇`
#[inline]
pub fn residual_switching_function(form: ResidualForm, disp: f64, vel: f64, accel: f64) -> f64 {
    match form {
        ResidualForm::DispVel => disp * vel,
        ResidualForm::AccelVel => -accel * vel,
        ResidualForm::Inverted => -disp * vel,
    }
}

/// The residual on-off law (4.3 / 6.3 / E4) on an exact or estimated state.
#[inline]
pub fn residual_law(form: ResidualForm, disp: f64, vel: f64, accel: f64) -> bool {
    residual_switching_function(form, disp, vel, accel) >= 0.0
}

/// The shock-stage schedule (3.3): coils on until `Δt1` after the onset, off until `Δt2`
/// after the pulse of duration `τ` ended, on afterwards. `t` is the time since the onset.
#[inline]
pub fn shock_stage_law(t: f64, tau: f64, onset_delay: f64, end_delay: f64) -> bool {
    !(t >= onset_delay && t < tau + end_delay)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn residual_law_quadrants() {
        // 4.3: first and third quadrants of the phase plane (v, v̇) are stiff.
        assert!(residual_law(ResidualForm::DispVel, 1.0, 1.0, -1.0));
        assert!(residual_law(ResidualForm::DispVel, -1.0, -1.0, 1.0));
        assert!(!residual_law(ResidualForm::DispVel, 1.0, -1.0, -1.0));
        assert!(!residual_law(ResidualForm::DispVel, -1.0, 1.0, 1.0));
        // 6.3 agrees with 4.3 for a harmonic motion (ẍ = −ω²x).
        for (v, vd) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
            assert_eq!(
                residual_law(ResidualForm::DispVel, v, vd, -4.0 * v),
                residual_law(ResidualForm::AccelVel, v, vd, -4.0 * v)
            );
            assert_ne!(
                residual_law(ResidualForm::DispVel, v, vd, 0.0),
                residual_law(ResidualForm::Inverted, v, vd, 0.0)
            );
        }
    }

    #[test]
    fn shock_schedule_3_3() {
        let (tau, d1, d2) = (1.0, 0.1, 0.2);
        assert!(shock_stage_law(0.05, tau, d1, d2));
        assert!(!shock_stage_law(0.1, tau, d1, d2));
        assert!(!shock_stage_law(1.19, tau, d1, d2));
        assert!(shock_stage_law(1.2, tau, d1, d2));
        assert!(!shock_stage_law(0.0, tau, 0.0, 0.0));
    }
}
