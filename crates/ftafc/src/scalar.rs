//! The numbers the controller is written over: [`Scalar`] (an `f64` or a num-dual dual number
//! of any nesting depth, so the partial derivatives of the virtual controls are exact), the
//! seeding of dual numbers, and the highest plant order the controller supports. The bottom
//! floor: it imports nothing of the crate ([`crate::law::Real`] extends it for the laws).

/// Highest plant order the controller supports (derivatives nest to depth `n - 1`).
pub const MAX_ORDER: usize = 5;

/// The scalar type the controller, plants and references are written over: `f64` or any
/// (nested) num-dual number with `f64` as its primitive.
pub trait Scalar: num_dual::DualNum<Primitive = f64> + Copy {}
impl<T: num_dual::DualNum<Primitive = f64> + Copy> Scalar for T {}

/// Seeding of dual numbers: the one place a point becomes duals in a direction, so every
/// derivative of the loop (Jacobian columns, input gains, Jacobian-vector products, the
/// one-pass gradient) is taken the same way.
pub(crate) mod seed {
    use num_dual::{Dual64, DualSVec};

    /// `y + eps v`: the point `y` moving in the direction `v` (a Jacobian-vector product).
    #[cfg_attr(not(feature = "diffsol"), allow(dead_code))]
    pub(crate) fn direction(y: &[f64], v: &[f64], out: &mut [Dual64]) {
        for (o, (&a, &b)) in out.iter_mut().zip(y.iter().zip(v)) {
            *o = Dual64::new(a, b);
        }
    }

    /// `y + eps e_k`: the point `y` moving along its coordinate `k` (one Jacobian column).
    pub(crate) fn unit(y: &[f64], k: usize, out: &mut [Dual64]) {
        for (i, (o, &a)) in out.iter_mut().zip(y).enumerate() {
            *o = Dual64::new(a, if i == k { 1.0 } else { 0.0 });
        }
    }

    /// `y` as gradient numbers over all its coordinates (the whole Jacobian in one pass).
    pub(crate) fn gradient<const K: usize>(y: &[f64], out: &mut [DualSVec<f64, K>]) {
        for (k, (o, &a)) in out.iter_mut().zip(y).enumerate() {
            *o = DualSVec::<f64, K>::from_re(a).derivative(k);
        }
    }
}
