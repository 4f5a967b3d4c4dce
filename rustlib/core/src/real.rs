//! The scalar type of differentiable kernels.
//!
//! Kernels are generic over [`Real`] so the same code runs in `f32` for
//! production and in `f64` for central-difference gradient checks (DESIGN.md
//! section 3: storage is f32, gradient checks run in f64; the checks'
//! helpers are test code, in `limber_testkit::gradient`).

/// A floating-point scalar usable by every differentiable kernel.
pub trait Real:
    num_traits::Float
    + num_traits::FloatConst
    + std::iter::Sum
    + std::ops::AddAssign
    + std::ops::SubAssign
    + std::ops::MulAssign
    + std::fmt::Debug
    + Default
    + Send
    + Sync
    + 'static
{
    /// Converts from `f64` (rounding for `f32`).
    fn of(x: f64) -> Self;
    /// Converts to `f64` exactly.
    fn to64(self) -> f64;
}

impl Real for f32 {
    fn of(x: f64) -> Self {
        x as f32
    }
    fn to64(self) -> f64 {
        self as f64
    }
}

impl Real for f64 {
    fn of(x: f64) -> Self {
        x
    }
    fn to64(self) -> f64 {
        self
    }
}
