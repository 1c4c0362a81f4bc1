//! The paper's first-order quadrotor model (eqs. 2-5) and its
//! linear-in-parameters forms.
//!
//! `xddot_b = Ku u - Kv xdot_b`, with `Ku = diag(k1, k3, k5, k7)` and
//! `Kv = diag(k2, k4, k6, k8)`. Inverted, `u = M xi` with
//! `xi = [1/k1, 1/k3, 1/k5, 1/k7, k2/k1, k4/k3, k6/k5, k8/k7]`.

use crate::core::frames::Vec4;
use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

/// The 8 model parameters in the paper's order.
pub type Xi = SVector<f64, 8>;
/// A 4 x 8 regressor (M of eq. 5 or G of eqs. 12-14).
pub type Regressor = SMatrix<f64, 4, 8>;

/// What the controller knows of the vehicle: pose `[x, y, z, psi]` in the
/// world frame and velocity `[vx_b, vy_b, vz, psidot]` in the body frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleState {
    pub pose: Vec4,
    pub vel_body: Vec4,
}

impl VehicleState {
    /// At rest at `pose`.
    pub fn at_rest(pose: Vec4) -> VehicleState {
        VehicleState {
            pose,
            vel_body: Vec4::zeros(),
        }
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.pose.iter().chain(self.vel_body.iter()).all(|v| v.is_finite())
    }
}

/// Gains of the model in physical form: `Ku` (command -> acceleration) and
/// `Kv` (velocity damping), per axis x, y, z, psi.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModelGains {
    pub ku: [f64; 4],
    pub kv: [f64; 4],
}

impl ModelGains {
    /// The identified AR.Drone 2.0 model (PAPER.md).
    pub const ARDRONE2: ModelGains = ModelGains {
        ku: [4.72, 6.23, 2.65, 2.38],
        kv: [0.28, 0.53, 2.58, 1.52],
    };

    /// `xi` from `(Ku, Kv)`.
    pub fn to_xi(&self) -> Xi {
        let mut xi = Xi::zeros();
        for i in 0..4 {
            xi[i] = 1.0 / self.ku[i];
            xi[i + 4] = self.kv[i] / self.ku[i];
        }
        xi
    }

    /// `(Ku, Kv)` from `xi`; `None` unless xi1..xi4 are finite and > 0.
    pub fn from_xi(xi: &Xi) -> Option<ModelGains> {
        let mut g = ModelGains {
            ku: [0.0; 4],
            kv: [0.0; 4],
        };
        for i in 0..4 {
            if !(xi[i].is_finite() && xi[i] > 0.0 && xi[i + 4].is_finite()) {
                return None;
            }
            g.ku[i] = 1.0 / xi[i];
            g.kv[i] = xi[i + 4] / xi[i];
        }
        Some(g)
    }

    /// Steady-state body speed per axis for a full command (`Ku / Kv`).
    pub fn steady_state_speed(&self) -> [f64; 4] {
        std::array::from_fn(|i| self.ku[i] / self.kv[i])
    }

    /// Body acceleration the model predicts for command `u` at velocity `v`.
    #[inline]
    pub fn acceleration(&self, u: &Vec4, v: &Vec4) -> Vec4 {
        Vec4::from_fn(|i, _| self.ku[i] * u[i] - self.kv[i] * v[i])
    }
}

/// `M = [diag(xddot_b) | diag(xdot_b)]` of eq. 5, so that `u = M xi`.
pub fn regressor_m(acc_body: &Vec4, vel_body: &Vec4) -> Regressor {
    diag_pair(acc_body, vel_body)
}

/// `G` of eqs. 12-14 for `sigma = du_k/dt + Kd (u_k - xdot_b)`: axis i has
/// `sigma_i` at column i and its own velocity at column i + 4.
pub fn regressor_g(sigma: &Vec4, vel_body: &Vec4) -> Regressor {
    diag_pair(sigma, vel_body)
}

fn diag_pair(a: &Vec4, b: &Vec4) -> Regressor {
    let mut m = Regressor::zeros();
    for i in 0..4 {
        m[(i, i)] = a[i];
        m[(i, i + 4)] = b[i];
    }
    m
}

/// Apply a block-diagonal regressor to `xi` without the 32-entry product:
/// `(R xi)_i = a_i xi_i + b_i xi_{i+4}`.
#[inline]
pub fn apply_diag_pair(a: &Vec4, b: &Vec4, xi: &Xi) -> Vec4 {
    Vec4::from_fn(|i, _| a[i] * xi[i] + b[i] * xi[i + 4])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identified_xi_matches_paper() {
        let xi = ModelGains::ARDRONE2.to_xi();
        let paper = [0.2119, 0.1605, 0.3774, 0.4202, 0.0593, 0.0851, 0.9736, 0.6387];
        for i in 0..8 {
            assert!((xi[i] - paper[i]).abs() < 5e-5, "xi{} = {}", i + 1, xi[i]);
        }
    }

    #[test]
    fn xi_round_trip() {
        let g = ModelGains {
            ku: [14.72, 6.23, 2.65, 2.38],
            kv: [0.28, 0.53, 2.58, 1.52],
        };
        let back = ModelGains::from_xi(&g.to_xi()).unwrap();
        for i in 0..4 {
            assert!((back.ku[i] - g.ku[i]).abs() < 1e-12);
            assert!((back.kv[i] - g.kv[i]).abs() < 1e-12);
        }
        let mut bad = g.to_xi();
        bad[2] = 0.0;
        assert!(ModelGains::from_xi(&bad).is_none());
        bad[2] = f64::NAN;
        assert!(ModelGains::from_xi(&bad).is_none());
    }

    #[test]
    fn regressor_m_inverts_the_model() {
        let g = ModelGains::ARDRONE2;
        let u = Vec4::new(0.3, -0.7, 0.2, 0.9);
        let v = Vec4::new(1.0, 0.5, -0.4, 0.1);
        let acc = g.acceleration(&u, &v);
        let m = regressor_m(&acc, &v);
        let u_back = m * g.to_xi();
        assert!((u_back - u).norm() < 1e-12);
        assert!((apply_diag_pair(&acc, &v, &g.to_xi()) - u).norm() < 1e-12);
    }

    #[test]
    fn regressor_g_uses_each_axis_own_terms() {
        let s = Vec4::new(1.0, 2.0, 3.0, 4.0);
        let v = Vec4::new(5.0, 6.0, 7.0, 8.0);
        let g = regressor_g(&s, &v);
        for i in 0..4 {
            for j in 0..8 {
                let expect = if j == i {
                    s[i]
                } else if j == i + 4 {
                    v[i]
                } else {
                    0.0
                };
                assert_eq!(g[(i, j)], expect);
            }
        }
    }
}
