//! The paper's belief layout (MODEL.md section 2), in one place.

use aif_filtering::{BoundOrders, Convention, UpdateRules};
use std::ops::Range;

/// Named indices of the 16-entry belief (each temporal order has this layout).
///
/// | index | meaning |
/// |---|---|
/// | 0, 1, 2 | cue belief: `u_n`, `v_n`, strength |
/// | 3, 4 | camera belief: pitch, yaw (deg) |
/// | 5 .. 12 | visual latent `z` (8): `z0 = u_n`, `z1 = v_n`, `z2` = presence, `z3..z7` free |
/// | 13, 14, 15 | covert focus: amplitude `A`, centre `u_f`, `v_f` (normalized) |
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BeliefLayout;

impl BeliefLayout {
    /// Entries per order.
    pub const DIM: usize = 16;
    /// Cue belief entries.
    pub const CUE: Range<usize> = 0..3;
    /// Cued position, normalized `u`.
    pub const CUE_U: usize = 0;
    /// Cued position, normalized `v`.
    pub const CUE_V: usize = 1;
    /// Cue strength.
    pub const CUE_STRENGTH: usize = 2;
    /// Camera belief entries (pitch, yaw in degrees).
    pub const CAMERA: Range<usize> = 3..5;
    /// Camera pitch (deg, positive looks down).
    pub const PITCH_DEG: usize = 3;
    /// Camera yaw (deg, positive turns left).
    pub const YAW_DEG: usize = 4;
    /// Visual latent entries.
    pub const LATENT: Range<usize> = 5..13;
    /// Latent size.
    pub const LATENT_DIM: usize = 8;
    /// Sphere position, normalized `u` (latent `z0`).
    pub const Z_U: usize = 5;
    /// Sphere position, normalized `v` (latent `z1`).
    pub const Z_V: usize = 6;
    /// Sphere presence (latent `z2`).
    pub const Z_PRESENCE: usize = 7;
    /// Covert focus entries.
    pub const FOCUS: Range<usize> = 13..16;
    /// Focus amplitude `A`.
    pub const FOCUS_AMPLITUDE: usize = 13;
    /// Focus centre `u_f`.
    pub const FOCUS_U: usize = 14;
    /// Focus centre `v_f`.
    pub const FOCUS_V: usize = 15;
    /// Bounds of the amplitude, applied after every step (both conventions).
    pub const AMPLITUDE_BOUNDS: (f64, f64) = (0.1, 1.0);

    /// The update rules of a convention for this layout, with the amplitude
    /// bounded in the 0-th order only: [`update_rules_with`](Self::update_rules_with)
    /// with [`BoundOrders::Position`].
    pub fn update_rules(convention: Convention, dt: f64) -> UpdateRules {
        Self::update_rules_with(convention, dt, BoundOrders::Position)
    }

    /// The update rules of a convention for this layout: the generic rules of
    /// [`UpdateRules::for_convention`], the amplitude bounds in the given
    /// orders (the reference bounded both, MODEL.md section 10, which holds
    /// `A` at 1), and under `Reference` the dampers of MODEL.md section 6
    /// (trace term x0.1 on `A` and x0.01 on `(u_f, v_f)`; error term x0.001
    /// on `A`).
    pub fn update_rules_with(
        convention: Convention,
        dt: f64,
        amplitude_orders: BoundOrders,
    ) -> UpdateRules {
        let (lo, hi) = Self::AMPLITUDE_BOUNDS;
        let rules = UpdateRules::for_convention(convention, Self::DIM, dt).with_bound_in(
            Self::FOCUS_AMPLITUDE,
            lo,
            hi,
            amplitude_orders,
        );
        match convention {
            Convention::Exact => rules,
            Convention::Reference => rules
                .with_damper(
                    Self::FOCUS_AMPLITUDE,
                    REFERENCE_TRACE_DAMPER_AMPLITUDE,
                    REFERENCE_ERROR_DAMPER_AMPLITUDE,
                )
                .with_damper(Self::FOCUS_U, REFERENCE_TRACE_DAMPER_CENTRE, 1.0)
                .with_damper(Self::FOCUS_V, REFERENCE_TRACE_DAMPER_CENTRE, 1.0),
        }
    }
}

/// Reference damper of the trace term on the focus amplitude.
pub const REFERENCE_TRACE_DAMPER_AMPLITUDE: f64 = 0.1;
/// Reference damper of the trace term on the focus centre.
pub const REFERENCE_TRACE_DAMPER_CENTRE: f64 = 0.01;
/// Reference damper of the error term on the focus amplitude.
pub const REFERENCE_ERROR_DAMPER_AMPLITUDE: f64 = 0.001;

/// A read-only typed view of one order of a belief.
#[derive(Debug, Clone, Copy)]
pub struct BeliefView<'a>(pub &'a [f64]);

impl BeliefView<'_> {
    /// Cued position `(u_n, v_n)`.
    pub fn cue_position(&self) -> [f64; 2] {
        [self.0[BeliefLayout::CUE_U], self.0[BeliefLayout::CUE_V]]
    }
    /// Cue strength.
    pub fn cue_strength(&self) -> f64 {
        self.0[BeliefLayout::CUE_STRENGTH]
    }
    /// Camera `(pitch, yaw)` in degrees.
    pub fn camera_deg(&self) -> [f64; 2] {
        [
            self.0[BeliefLayout::PITCH_DEG],
            self.0[BeliefLayout::YAW_DEG],
        ]
    }
    /// The visual latent.
    pub fn latent(&self) -> &[f64] {
        &self.0[BeliefLayout::LATENT]
    }
    /// Believed sphere position `(z0, z1)` (normalized).
    pub fn target_position(&self) -> [f64; 2] {
        [self.0[BeliefLayout::Z_U], self.0[BeliefLayout::Z_V]]
    }
    /// Presence `z2`.
    pub fn presence(&self) -> f64 {
        self.0[BeliefLayout::Z_PRESENCE]
    }
    /// Focus amplitude `A`.
    pub fn focus_amplitude(&self) -> f64 {
        self.0[BeliefLayout::FOCUS_AMPLITUDE]
    }
    /// Focus centre `(u_f, v_f)`.
    pub fn focus_centre(&self) -> [f64; 2] {
        [self.0[BeliefLayout::FOCUS_U], self.0[BeliefLayout::FOCUS_V]]
    }
}
