//! Data that crosses between the model-sheet stages. Every stage reads and
//! writes these plain types, so each can be tested on its own.
//!
//! Conventions: drawings are sRGB (values in [0, 1]); palette colours are
//! sRGB too, and compared in CIELAB (`crate::image::srgb_to_lab`). Label
//! images hold one `u32` per pixel, row-major like [`Image`], with
//! [`BACKGROUND`] outside the character's mask. Views are indexed in input
//! order; `yaw_deg` follows DESIGN.md section 3.

use crate::image::{Image, Mask};
use crate::render::Camera;

/// The label of pixels outside a drawing's mask (and of triangles that no
/// view sees, before colouring fills them in).
pub const BACKGROUND: u32 = u32::MAX;

/// One drawing of the sheet, as given by the user.
#[derive(Debug, Clone)]
pub struct SheetView {
    /// The drawing, sRGB; alpha is ignored (the mask says what is character).
    pub image: Image,
    /// The character's silhouette in this drawing.
    pub mask: Mask,
    /// The view's yaw in degrees (DESIGN.md section 3).
    pub yaw_deg: f64,
}

/// A coarse user mask around a fine detail (eyes, a logo) in one view.
#[derive(Debug, Clone)]
pub struct DecalMask {
    /// Index of the view the mask belongs to.
    pub view: usize,
    /// Same size as that view's drawing.
    pub mask: Mask,
}

/// The decomposition of one drawing (Sec. 4).
#[derive(Debug, Clone)]
pub struct DecomposedView {
    /// The view-dependent line layer (1 = line pixel).
    pub lines: Mask,
    /// `Y^k` of Eq. 2: a palette index per pixel inside the mask,
    /// [`BACKGROUND`] outside. Pixels under removed lines and under decals
    /// are labelled too.
    pub labels: Vec<u32>,
    /// `I_col^k` of Eq. 3: the flat colour layer, sRGB, alpha = mask.
    pub colour: Image,
}

/// The pixels of one decal after chroma-keying its background (Sec. 4).
#[derive(Debug, Clone)]
pub struct DecalLayer {
    /// The view it was drawn in.
    pub view: usize,
    /// The palette label the decal sits on (removed by chroma key).
    pub background_label: u32,
    /// Kept pixels: (x, y) in the view's drawing and their sRGB colour.
    pub pixels: Vec<([u32; 2], [f32; 3])>,
}

/// Everything Sec. 4 produces.
#[derive(Debug, Clone)]
pub struct Decomposition {
    /// The global palette `P = {c_1 .. c_L}` of Eq. 1, sRGB.
    pub palette: Vec<[f32; 3]>,
    /// One per input view, same order.
    pub views: Vec<DecomposedView>,
    /// One per decal mask, same order.
    pub decals: Vec<DecalLayer>,
}

/// The fitted view of one drawing (Sec. 5.1): an orthographic camera whose
/// rotation comes from the yaw and whose `ortho_scale` and position carry
/// the fitted scale `s_k` and translation `t_k`.
#[derive(Debug, Clone)]
pub struct FittedView {
    pub camera: Camera,
}
