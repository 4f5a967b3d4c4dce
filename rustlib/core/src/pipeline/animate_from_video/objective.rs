//! Eq. 12's objective over the animation model's frames.

use serde::Serialize;

/// Eq. 12's terms, unweighted, averaged over frames.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LossTerms {
    pub silhouette: f64,
    pub colour: f64,
    pub shape: f64,
    pub joint: f64,
    pub arap: f64,
    pub normal: f64,
    /// The weighted total.
    pub total: f64,
}
