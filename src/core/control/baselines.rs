//! The two baselines users already have: velocity feed-forward with a
//! position gain (`v_d + kp e`), and the autopilot's own position
//! controller given the reference. The feedforward baseline flies on the
//! drift observer too (`FeedforwardGains::observer`), so that it differs
//! from the compensated cases by the law alone.

use super::{ControlOutput, Controller, ModelFrame};
use crate::core::frames::Vec4;
use crate::core::model::VehicleState;
use crate::core::trajectory::Reference;

impl Controller {
    pub(super) fn feedforward(&self, state: &VehicleState, reference: &Reference) -> ControlOutput {
        let g = &self.cfg.feedforward;
        let err = super::pose_error(state, reference);
        let fold = !g.accel_in_setpoint;
        // The same layer beneath the law as the compensated cases: the
        // drift between the autopilot's two estimates taken out.
        let drift = if g.observer { self.drift.drift() } else { Vec4::zeros() };
        let v = Vec4::from_fn(|i, _| reference.vel[i] + g.kp[i] * err[i] + if fold { g.ka[i] * reference.acc[i] } else { 0.0 } - drift[i]);
        let (u, saturated) = Self::clamp_command(&self.scale_down(&v));
        ControlOutput {
            u,
            acc_ff: if fold {
                None
            } else {
                Self::finite_acc([reference.acc[0], reference.acc[1], reference.acc[2]])
            },
            u_k: v,
            saturated,
            ..ControlOutput::zero(ModelFrame::World)
        }
    }

    pub(super) fn autopilot(&self, reference: &Reference) -> ControlOutput {
        let (u, saturated) = Self::clamp_command(&self.scale_down(&reference.vel));
        ControlOutput {
            u,
            acc_ff: Self::finite_acc([reference.acc[0], reference.acc[1], reference.acc[2]]),
            position: Some(reference.pose),
            u_k: reference.vel,
            saturated,
            ..ControlOutput::zero(ModelFrame::World)
        }
    }
}
