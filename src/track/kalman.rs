//! A constant-velocity Kalman filter on a box: state `[cx, cy, w, h, vcx, vcy, vw, vh]` (px and
//! px a frame), measurement `[cx, cy, w, h]`. The noise scales with the box's size, as ByteTrack's
//! does (σ of 1/20 of the size for positions, 1/160 for velocities), so that one filter serves
//! near and far fruit.

use nalgebra::{SMatrix, SVector};

type M8 = SMatrix<f64, 8, 8>;
type M4 = SMatrix<f64, 4, 4>;
type M48 = SMatrix<f64, 4, 8>;
type V8 = SVector<f64, 8>;
type V4 = SVector<f64, 4>;

const STD_POS: f64 = 1.0 / 20.0;
const STD_VEL: f64 = 1.0 / 160.0;

/// The filter's state: mean and covariance.
#[derive(Debug, Clone)]
pub(crate) struct BoxFilter {
    mean: V8,
    cov: M8,
}

fn size_scale(w: f64, h: f64) -> [f64; 4] {
    [w, h, w, h].map(|s| s.max(1.0))
}

impl BoxFilter {
    /// A filter at box `z` (`[cx, cy, w, h]`, px) moving at `vel` (px a frame).
    pub(crate) fn new(z: [f64; 4], vel: [f64; 2]) -> Self {
        let s = size_scale(z[2], z[3]);
        let mut mean = V8::zeros();
        for k in 0..4 {
            mean[k] = z[k];
        }
        mean[4] = vel[0];
        mean[5] = vel[1];
        let mut cov = M8::zeros();
        for k in 0..4 {
            cov[(k, k)] = (2.0 * STD_POS * s[k]).powi(2);
            cov[(k + 4, k + 4)] = (10.0 * STD_VEL * s[k]).powi(2);
        }
        BoxFilter { mean, cov }
    }

    /// One frame ahead.
    pub(crate) fn predict(&mut self) {
        let s = size_scale(self.mean[2], self.mean[3]);
        let mut f = M8::identity();
        for k in 0..4 {
            f[(k, k + 4)] = 1.0;
        }
        let mut q = M8::zeros();
        for k in 0..4 {
            q[(k, k)] = (STD_POS * s[k]).powi(2);
            q[(k + 4, k + 4)] = (STD_VEL * s[k]).powi(2);
        }
        self.mean = f * self.mean;
        self.cov = f * self.cov * f.transpose() + q;
        // Keep the size positive whatever the velocity did.
        self.mean[2] = self.mean[2].max(1.0);
        self.mean[3] = self.mean[3].max(1.0);
    }

    /// Moves the box (and its velocity, as camera motion persists) by `d` px.
    pub(crate) fn shift(&mut self, d: [f64; 2]) {
        self.mean[0] += d[0];
        self.mean[1] += d[1];
        self.mean[4] += d[0];
        self.mean[5] += d[1];
    }

    /// Corrects the state with a measured box `z` (`[cx, cy, w, h]`, px).
    pub(crate) fn update(&mut self, z: [f64; 4]) {
        let s = size_scale(self.mean[2], self.mean[3]);
        let mut h = M48::zeros();
        for k in 0..4 {
            h[(k, k)] = 1.0;
        }
        let r = M4::from_diagonal(&V4::from_fn(|k, _| (STD_POS * s[k]).powi(2)));
        let pht = self.cov * h.transpose();
        let innovation_cov = h * pht + r;
        let Some(inv) = innovation_cov.try_inverse() else {
            return;
        };
        let gain = pht * inv;
        let y = V4::from_column_slice(&z) - h * self.mean;
        self.mean += gain * y;
        self.cov = (M8::identity() - gain * h) * self.cov;
    }

    /// Sets the centre's velocity to `vel` (px a frame) and stops the size from changing: a lost
    /// track moves with the scene.
    pub(crate) fn coast(&mut self, vel: [f64; 2]) {
        self.mean[4] = vel[0];
        self.mean[5] = vel[1];
        self.mean[6] = 0.0;
        self.mean[7] = 0.0;
    }

    /// The predicted or corrected box, `[cx, cy, w, h]`, px.
    pub(crate) fn state(&self) -> [f64; 4] {
        [self.mean[0], self.mean[1], self.mean[2], self.mean[3]]
    }

    /// The centre's velocity, px a frame.
    pub(crate) fn velocity(&self) -> [f64; 2] {
        [self.mean[4], self.mean[5]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learns_a_constant_velocity() {
        let mut f = BoxFilter::new([100.0, 50.0, 40.0, 40.0], [0.0, 0.0]);
        for k in 1..30 {
            f.predict();
            f.update([100.0 + 7.0 * k as f64, 50.0 - 2.0 * k as f64, 40.0, 40.0]);
        }
        let v = f.velocity();
        assert!((v[0] - 7.0).abs() < 0.3 && (v[1] + 2.0).abs() < 0.3, "{v:?}");
        f.predict();
        assert!((f.state()[0] - (100.0 + 7.0 * 30.0)).abs() < 1.0, "{:?}", f.state());
    }
}
