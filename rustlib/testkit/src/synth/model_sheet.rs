//! Synthetic model sheets with known answers (paper 003's setting, built so
//! every stage of the model-sheet pipeline can be scored against the truth).
//!
//! [`synthetic_sheet`] builds a flat-coloured stylised figure (head, hair
//! cap, torso with shirt and trousers, sleeved arms, hands, legs, shoes: 11
//! closed ellipsoid shells, 5 palette labels), facing -Y with Z up
//! (DESIGN.md section 3), and draws it as a turnaround of 3 to 8
//! orthographic views, each as a hand-drawn sheet would be:
//! - flat label colours, black lines on the silhouette (drawn inside it),
//!   on label boundaries and on the contours where one part passes in front
//!   of another, antialiased by `supersample x supersample` box filtering;
//! - decals in one view each: two eyes (dark ellipses with a white
//!   highlight) on the face in the front view, a star on the back in the
//!   view nearest yaw 180;
//! - each view drawn with its own slightly different orthographic camera
//!   (scale and offset: drawings on a sheet are not perfectly aligned) and
//!   distorted by its own smooth random cubic B-spline warp (the hand-drawn
//!   inconsistency, Eq. 6).
//!
//! It also returns the "generator's" base mesh (the truth with changed
//! proportions and a coarser tessellation, coloured approximately), the
//! true cameras, warps, face labels, palette and decal points that the
//! pipeline is not given. Everything is a pure function of [`SheetSpec`].
//!
//! Warp convention (paper Eq. 7, `W^k(I)(p) = I(p + D^k(p))`): a truth
//! surface point that the true camera renders at pixel `p` is drawn at
//! `p + D^k(p)`, with `D^k` the stored [`BsplineGrid`]. So
//! `warp_image(drawing, true_warp)` gives back (up to resampling) the
//! undistorted render, exactly what the pipeline's ray warps should find.
//! The drawing is made by inverting `p -> p + D(p)` per drawing pixel with a
//! fixed-point iteration (a contraction while `|dD/dp| < 1`, which the smooth
//! warps here satisfy by a wide margin).

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use limber_core::error::{Error, Result};
use limber_core::image::{
    distance_transform, lab_to_srgb, sample_bilinear, srgb_to_lab, BsplineGrid, Image, Mask, Raster,
};
use limber_core::mesh::shapes::uv_sphere;
use limber_core::mesh::{Bvh, TriMesh};
use limber_core::pipeline::model_sheet::types::{DecalMask, SheetView, BACKGROUND};
use limber_core::render::{rasterize, Camera, NO_TRIANGLE};

/// Palette label of skin (face, forearms, hands).
pub const SKIN: u32 = 0;
/// Palette label of the hair cap.
pub const HAIR: u32 = 1;
/// Palette label of the shirt (upper torso, sleeves).
pub const SHIRT: u32 = 2;
/// Palette label of the trousers (lower torso, legs).
pub const TROUSERS: u32 = 3;
/// Palette label of the shoes.
pub const SHOES: u32 = 4;
/// Number of palette labels of the synthetic character.
pub const LABEL_COUNT: usize = 5;

/// What to generate. Sizes in pixels refer to `resolution`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SheetSpec {
    /// Number of views, 3..=8. 3 gives yaws 0, 90, 180 (front, left side,
    /// back); K >= 4 gives `360 k / K` (4: 0, 90, 180, 270; 8: every 45).
    /// Default 4 (the middle case).
    pub views: usize,
    /// Square drawing size in pixels, 32..=4096. Default 256 (fast tests).
    pub resolution: u32,
    /// Seed of every random draw (palette shades, proportions, camera
    /// jitter, warps). Default 0.
    pub seed: u64,
    /// Largest displacement of each view's warp, in pixels (the warp is
    /// rescaled so that `max_p |D(p)|` equals this exactly). Default 4 px at
    /// 256 px (1.6 % of the view, a visible but plausible hand-drawn
    /// inconsistency; our choice).
    pub warp_amplitude_px: f32,
    /// Width of the black lines in pixels. Default 2 px at 256 px.
    pub line_width_px: f32,
    /// How far the base mesh's proportions are from the truth: 1 means head
    /// +12 %, limbs 8 % shorter and 15 % thicker, torso 10 % wider (the
    /// issue's example); 0 keeps the truth's proportions (only the coarser
    /// tessellation and approximate colours differ). Default 1.
    pub proportion_change: f32,
    /// Supersampling factor per axis for antialiasing, 1..=4. Default 3.
    pub supersample: u32,
    /// Scale of the per-view camera misalignment: 1 means ortho scale within
    /// +-4 % and offsets within +-3 % of the view size. Default 1.
    pub camera_jitter: f32,
    /// Control points per side of each view's warp grid (>= 4). Default 6:
    /// a few smooth bumps across the figure, as a hand's drift would give.
    pub warp_grid: usize,
}

impl Default for SheetSpec {
    fn default() -> Self {
        Self {
            views: 4,
            resolution: 256,
            seed: 0,
            warp_amplitude_px: 4.0,
            line_width_px: 2.0,
            proportion_change: 1.0,
            supersample: 3,
            camera_jitter: 1.0,
            warp_grid: 6,
        }
    }
}

impl SheetSpec {
    /// The default spec at another resolution with the pixel sizes (warp
    /// amplitude, line width) scaled along, so the sheet looks the same.
    pub fn at_resolution(views: usize, resolution: u32, seed: u64) -> Self {
        let d = Self::default();
        let k = resolution as f32 / d.resolution as f32;
        Self {
            views,
            resolution,
            seed,
            warp_amplitude_px: d.warp_amplitude_px * k,
            line_width_px: d.line_width_px * k,
            ..d
        }
    }

    fn validate(&self) -> Result<()> {
        if !(3..=8).contains(&self.views) {
            return Err(Error::input(format!(
                "synthetic sheet views is {}; choose 3 to 8 views",
                self.views
            )));
        }
        if !(32..=4096).contains(&self.resolution) {
            return Err(Error::input(format!(
                "synthetic sheet resolution is {} px; choose 32 to 4096",
                self.resolution
            )));
        }
        if !(1..=4).contains(&self.supersample) {
            return Err(Error::input(format!(
                "supersample is {}; choose 1 to 4 samples per axis",
                self.supersample
            )));
        }
        let r = self.resolution as f32;
        if !(self.warp_amplitude_px.is_finite()
            && self.warp_amplitude_px >= 0.0
            && self.warp_amplitude_px <= r / 8.0)
        {
            return Err(Error::input(format!(
                "warp_amplitude_px is {}; it must lie in [0, resolution / 8 = {}]",
                self.warp_amplitude_px,
                r / 8.0
            )));
        }
        if !(self.line_width_px.is_finite()
            && self.line_width_px > 0.0
            && self.line_width_px <= r / 16.0)
        {
            return Err(Error::input(format!(
                "line_width_px is {}; it must lie in (0, resolution / 16 = {}]",
                self.line_width_px,
                r / 16.0
            )));
        }
        if !(self.proportion_change.is_finite() && (0.0..=3.0).contains(&self.proportion_change)) {
            return Err(Error::input(format!(
                "proportion_change is {}; it must lie in [0, 3] (1 = the default change)",
                self.proportion_change
            )));
        }
        if !(self.camera_jitter.is_finite() && (0.0..=3.0).contains(&self.camera_jitter)) {
            return Err(Error::input(format!(
                "camera_jitter is {}; it must lie in [0, 3] (1 = the default misalignment)",
                self.camera_jitter
            )));
        }
        if !(4..=32).contains(&self.warp_grid) {
            return Err(Error::input(format!(
                "warp_grid is {}; a cubic B-spline grid needs 4 to 32 control points per side",
                self.warp_grid
            )));
        }
        Ok(())
    }
}

/// A decal's ground truth: the truth-surface points its pixels show in its
/// view (one per drawing pixel, taken before the view's warp) and colours.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrueDecal {
    /// Index of the view it is drawn in.
    pub view: usize,
    /// `left_eye`, `right_eye` or `back_star`.
    pub name: String,
    /// Points on the truth surface, Blender space.
    pub points: Vec<[f32; 3]>,
    /// The decal's main ink colour, sRGB.
    pub colour: [f32; 3],
    /// The sRGB colour of each point (an eye's highlight is white).
    pub point_colours: Vec<[f32; 3]>,
}

/// A synthetic model sheet and its ground truth.
#[derive(Debug, Clone)]
pub struct SyntheticSheet {
    /// The true character: closed ellipsoid shells, Blender space.
    pub truth: TriMesh,
    /// Palette label of every truth triangle (index into `truth_palette`).
    pub truth_face_labels: Vec<u32>,
    /// Which shell (part) every truth triangle belongs to, 0..[`PART_NAMES`].
    pub truth_face_parts: Vec<u32>,
    /// The palette, sRGB, indexed by label ([`SKIN`], [`HAIR`], ...).
    pub truth_palette: Vec<[f32; 3]>,
    /// The generator's mesh: same parts, changed proportions, coarser.
    pub base: TriMesh,
    /// Approximate sRGB colour per base vertex: the truth label at the
    /// closest truth point, shifted in hue and lightness.
    pub base_colours: Vec<[f32; 3]>,
    /// The drawings (sRGB, alpha = mask), in turnaround order.
    pub views: Vec<SheetView>,
    /// The camera each drawing was made with (not given to the pipeline).
    pub true_cameras: Vec<Camera>,
    /// Each drawing's warp in the convention of Eq. 7 (module docs).
    pub true_warps: Vec<BsplineGrid<f32>>,
    /// Coarse user masks: each decal's bounding box in its drawing, dilated.
    pub decal_masks: Vec<DecalMask>,
    /// One per decal mask, same order.
    pub true_decals: Vec<TrueDecal>,
}

/// Names of the character's parts, indexed like `truth_face_parts`.
pub const PART_NAMES: [&str; 11] = [
    "shoe.L", "shoe.R", "leg.L", "leg.R", "torso", "arm.L", "arm.R", "hand.L", "hand.R", "head",
    "hair",
];

/// How a part's faces get their label: one label, or split by a plane
/// (faces whose centroid `c` has `dot(c - origin, dir) < offset` get
/// `below`, the others `above`).
#[derive(Debug, Clone, Copy)]
enum LabelRule {
    Fixed(u32),
    Split {
        origin: Vec3,
        dir: Vec3,
        offset: f32,
        below: u32,
        above: u32,
    },
}

/// One closed shell: an ellipsoid with centre, orthonormal right-handed
/// axes (x, y, z) and radii along them.
#[derive(Debug, Clone, Copy)]
struct Part {
    centre: Vec3,
    axes: [Vec3; 3],
    radii: Vec3,
    rule: LabelRule,
}

/// Proportion factors of the character (1 = the reference figure).
#[derive(Debug, Clone, Copy)]
struct Proportions {
    head: f32,
    limb_length: f32,
    limb_thickness: f32,
    torso_width: f32,
}

/// Key points the decals are defined from.
#[derive(Debug, Clone, Copy)]
struct Anchors {
    head_centre: Vec3,
    head_radius: f32,
    torso_centre: Vec3,
}

const PART_HEAD: u32 = 9;
const PART_TORSO: u32 = 4;

/// The figure's parts for the given proportions (feet on z = 0, facing -Y,
/// arms in an A-pose 25 degrees from vertical, left side on +X).
fn figure(p: &Proportions) -> (Vec<Part>, Anchors) {
    let axis_aligned = [Vec3::X, Vec3::Y, Vec3::Z];
    let mut parts = Vec::new();
    let leg_half = 0.42 * p.limb_length;
    let leg_r = 0.075 * p.limb_thickness;
    let hip_z = 0.08 + 2.0 * leg_half;
    let torso_r = Vec3::new(0.19 * p.torso_width, 0.12 * p.torso_width, 0.33);
    let torso_c = Vec3::new(0.0, 0.0, hip_z + 0.24);
    let torso_top = torso_c.z + torso_r.z;
    for sx in [1.0f32, -1.0] {
        parts.push(Part {
            centre: Vec3::new(0.1 * sx, -0.04, 0.06),
            axes: axis_aligned,
            radii: Vec3::new(0.065 * p.limb_thickness, 0.12, 0.06),
            rule: LabelRule::Fixed(SHOES),
        });
    }
    for sx in [1.0f32, -1.0] {
        parts.push(Part {
            centre: Vec3::new(0.1 * sx, 0.0, 0.08 + leg_half),
            axes: axis_aligned,
            radii: Vec3::new(leg_r, leg_r, leg_half + 0.02),
            rule: LabelRule::Fixed(TROUSERS),
        });
    }
    parts.push(Part {
        centre: torso_c,
        axes: axis_aligned,
        radii: torso_r,
        rule: LabelRule::Split {
            origin: Vec3::new(0.0, 0.0, hip_z + 0.03),
            dir: Vec3::Z,
            offset: 0.0,
            below: TROUSERS,
            above: SHIRT,
        },
    });
    let arm_half = 0.28 * p.limb_length;
    let arm_r = 0.05 * p.limb_thickness;
    let (sa, ca) = 25f32.to_radians().sin_cos();
    let mut hands = Vec::new();
    for sx in [1.0f32, -1.0] {
        let shoulder = Vec3::new(0.15 * p.torso_width * sx, 0.0, torso_top - 0.1);
        let d = Vec3::new(sa * sx, 0.0, -ca);
        let ax = Vec3::Y.cross(d);
        parts.push(Part {
            centre: shoulder + d * arm_half,
            axes: [ax, Vec3::Y, d],
            radii: Vec3::new(arm_r, arm_r, arm_half + 0.02),
            rule: LabelRule::Split {
                origin: shoulder,
                dir: d,
                offset: arm_half * 1.1,
                below: SHIRT,
                above: SKIN,
            },
        });
        hands.push(shoulder + d * (2.0 * arm_half + 0.03));
    }
    for h in hands {
        parts.push(Part {
            centre: h,
            axes: axis_aligned,
            radii: Vec3::splat(0.055 * p.limb_thickness),
            rule: LabelRule::Fixed(SKIN),
        });
    }
    let head_r = 0.17 * p.head;
    let head_c = Vec3::new(0.0, 0.0, torso_top - 0.03 + head_r);
    parts.push(Part {
        centre: head_c,
        axes: axis_aligned,
        radii: Vec3::splat(head_r),
        rule: LabelRule::Fixed(SKIN),
    });
    // The hair cap sits a little back and up, so the face shows in front.
    parts.push(Part {
        centre: head_c + Vec3::new(0.0, 0.025, 0.04) * p.head,
        axes: axis_aligned,
        radii: Vec3::new(1.06, 1.06, 0.98) * head_r,
        rule: LabelRule::Fixed(HAIR),
    });
    (
        parts,
        Anchors {
            head_centre: head_c,
            head_radius: head_r,
            torso_centre: torso_c,
        },
    )
}

/// Tessellates the parts (UV ellipsoids) into one multi-shell mesh with a
/// label and a part index per triangle.
fn tessellate(
    parts: &[Part],
    segments: usize,
    rings: usize,
) -> Result<(TriMesh, Vec<u32>, Vec<u32>)> {
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    let mut labels = Vec::new();
    let mut part_of = Vec::new();
    for (pi, part) in parts.iter().enumerate() {
        let unit = uv_sphere(Vec3::ZERO, 1.0, segments, rings);
        let off = positions.len() as u32;
        positions.extend(unit.positions.iter().map(|q| {
            part.centre
                + part.axes[0] * (q.x * part.radii.x)
                + part.axes[1] * (q.y * part.radii.y)
                + part.axes[2] * (q.z * part.radii.z)
        }));
        for t in &unit.triangles {
            let tri = t.map(|v| v + off);
            let c = (positions[tri[0] as usize]
                + positions[tri[1] as usize]
                + positions[tri[2] as usize])
                / 3.0;
            let label = match part.rule {
                LabelRule::Fixed(l) => l,
                LabelRule::Split {
                    origin,
                    dir,
                    offset,
                    below,
                    above,
                } => {
                    if (c - origin).dot(dir) < offset {
                        below
                    } else {
                        above
                    }
                }
            };
            triangles.push(tri);
            labels.push(label);
            part_of.push(pi as u32);
        }
    }
    Ok((TriMesh::new(positions, triangles)?, labels, part_of))
}

/// The shape of one decal, in world coordinates of the view it is drawn in.
#[derive(Debug, Clone, Copy)]
enum DecalShape {
    /// An ellipse in the front view's (x, z) plane on the head's front half,
    /// with a white disk highlight.
    Eye {
        centre: [f32; 2],
        radii: [f32; 2],
        highlight: [f32; 2],
        highlight_radius: f32,
        front_of_y: f32,
    },
    /// A five-pointed star in the (x, z) plane on the torso's back half.
    Star {
        centre: [f32; 2],
        outer: f32,
        inner: f32,
        back_of_y: f32,
    },
}

const EYE_INK: [f32; 3] = [0.12, 0.08, 0.16];
const EYE_HIGHLIGHT: [f32; 3] = [1.0, 1.0, 1.0];
const STAR_INK: [f32; 3] = [0.98, 0.84, 0.18];

#[derive(Debug, Clone)]
struct DecalSpec {
    name: &'static str,
    view: usize,
    part: u32,
    shape: DecalShape,
    ink: [f32; 3],
}

impl DecalSpec {
    /// The decal's colour at truth-surface point `p` of part `part`, if the
    /// decal covers it.
    fn colour_at(&self, part: u32, p: Vec3) -> Option<[f32; 3]> {
        if part != self.part {
            return None;
        }
        match self.shape {
            DecalShape::Eye {
                centre,
                radii,
                highlight,
                highlight_radius,
                front_of_y,
            } => {
                if p.y >= front_of_y {
                    return None;
                }
                let (u, v) = ((p.x - centre[0]) / radii[0], (p.z - centre[1]) / radii[1]);
                if u * u + v * v > 1.0 {
                    return None;
                }
                let (hx, hz) = (p.x - highlight[0], p.z - highlight[1]);
                if hx * hx + hz * hz <= highlight_radius * highlight_radius {
                    Some(EYE_HIGHLIGHT)
                } else {
                    Some(self.ink)
                }
            }
            DecalShape::Star {
                centre,
                outer,
                inner,
                back_of_y,
            } => {
                if p.y <= back_of_y {
                    return None;
                }
                let (dx, dz) = (p.x - centre[0], p.z - centre[1]);
                let rho = (dx * dx + dz * dz).sqrt();
                // Star boundary: radius goes linearly from `outer` at each of
                // the 5 tips (first tip straight up) to `inner` between tips.
                let theta = dx.atan2(dz).rem_euclid(std::f32::consts::TAU);
                let sector = std::f32::consts::TAU / 5.0;
                let f = ((theta / sector).fract() - 0.5).abs() * 2.0; // 1 at tips, 0 between
                let limit = inner + (outer - inner) * f;
                (rho <= limit).then_some(self.ink)
            }
        }
    }
}

fn decal_specs(anchors: &Anchors, yaws: &[f64]) -> Vec<DecalSpec> {
    let h = anchors.head_radius;
    let hc = anchors.head_centre;
    let mut out = Vec::new();
    for (name, sx) in [("left_eye", 1.0f32), ("right_eye", -1.0)] {
        let ex = 0.06 / 0.17 * h * sx;
        let ez = hc.z - 0.005 / 0.17 * h;
        out.push(DecalSpec {
            name,
            view: 0,
            part: PART_HEAD,
            shape: DecalShape::Eye {
                centre: [ex, ez],
                radii: [0.028 / 0.17 * h, 0.04 / 0.17 * h],
                highlight: [ex + 0.009 / 0.17 * h, ez + 0.015 / 0.17 * h],
                highlight_radius: 0.01 / 0.17 * h,
                front_of_y: hc.y,
            },
            ink: EYE_INK,
        });
    }
    let back = yaws
        .iter()
        .enumerate()
        .min_by(|a, b| {
            (a.1 - 180.0)
                .abs()
                .partial_cmp(&(b.1 - 180.0).abs())
                .unwrap_or(std::cmp::Ordering::Equal)
        })
        .map(|(i, _)| i)
        .unwrap_or(0);
    out.push(DecalSpec {
        name: "back_star",
        view: back,
        part: PART_TORSO,
        shape: DecalShape::Star {
            centre: [0.0, anchors.torso_centre.z + 0.08],
            outer: 0.085,
            inner: 0.038,
            back_of_y: anchors.torso_centre.y,
        },
        ink: STAR_INK,
    });
    out
}

/// The yaw angles of a turnaround of `k` views (see [`SheetSpec::views`]).
pub fn turnaround_yaws(k: usize) -> Vec<f64> {
    if k == 3 {
        vec![0.0, 90.0, 180.0]
    } else {
        (0..k).map(|i| 360.0 * i as f64 / k as f64).collect()
    }
}

/// A decal's truth-surface points and their sRGB colours, in one view.
type PointsAndColours = (Vec<[f32; 3]>, Vec<[f32; 3]>);

/// One undistorted view: a raster with channels (r, g, b, coverage, one
/// coverage per decal) at the output resolution, and each decal's points.
struct CleanView {
    raster: Raster<f32>,
    decal_points: Vec<PointsAndColours>,
}

/// Renders the truth through `camera` at `supersample` times its
/// resolution and box-filters down (module docs for the line rules).
#[allow(clippy::too_many_arguments)]
fn render_clean(
    truth: &TriMesh,
    labels: &[u32],
    parts: &[u32],
    palette: &[[f32; 3]],
    camera: &Camera,
    supersample: usize,
    line_width_px: f32,
    decals: &[&DecalSpec],
) -> Result<CleanView> {
    let ss = supersample;
    let mut cam_ss = camera.clone();
    cam_ss.resolution = [
        camera.resolution[0] * ss as u32,
        camera.resolution[1] * ss as u32,
    ];
    let view = cam_ss.view()?;
    let pts: Vec<[f32; 3]> = truth.positions.iter().map(|p| p.to_array()).collect();
    let proj = view.project::<f32>(&pts)?;
    let raster = rasterize(&proj.screen, &truth.triangles)?;
    let (w, h) = (raster.width, raster.height);
    let n = w * h;
    let key = |i: usize| -> (u32, u32) {
        match raster.triangle[i] {
            NO_TRIANGLE => (BACKGROUND, BACKGROUND),
            t => (labels[t as usize], parts[t as usize]),
        }
    };
    let background: Vec<u8> = (0..n)
        .map(|i| (raster.triangle[i] == NO_TRIANGLE) as u8)
        .collect();
    // Pixels inside the figure next to one with another (label, part): both
    // sides of every colour boundary and of every part-over-part contour.
    let boundary: Vec<u8> = (0..n)
        .into_par_iter()
        .map(|i| {
            let k = key(i);
            if k.0 == BACKGROUND {
                return 0;
            }
            let (x, y) = (i % w, i / w);
            let differs = |j: usize| {
                let kj = key(j);
                kj.0 != BACKGROUND && kj != k
            };
            ((x > 0 && differs(i - 1))
                || (x + 1 < w && differs(i + 1))
                || (y > 0 && differs(i - w))
                || (y + 1 < h && differs(i + w))) as u8
        })
        .collect();
    let to_bg = distance_transform(&Mask::new(w, h, background)?);
    let to_boundary = distance_transform(&Mask::new(w, h, boundary)?);
    let width_ss = line_width_px * ss as f32;
    // Silhouette lines: the `width_ss` pixels nearest the background, inside.
    // Boundary lines: the 2-pixel boundary band grown to `width_ss` total.
    let silhouette_limit = width_ss + 0.5;
    let boundary_limit = width_ss * 0.5 - 0.5;
    let nd = decals.len();
    // Per supersample pixel: (rgb, decal index or none, surface point).
    let samples: Vec<([f32; 3], Option<usize>, Vec3)> = (0..n)
        .into_par_iter()
        .map(|i| {
            let t = raster.triangle[i];
            if t == NO_TRIANGLE {
                return ([1.0; 3], None, Vec3::ZERO);
            }
            let b = raster.bary[i];
            let [a, bb, c] = truth.corners(t as usize);
            let p = a * b[0] + bb * b[1] + c * b[2];
            if to_bg.distance[i] <= silhouette_limit || to_boundary.distance[i] <= boundary_limit {
                return ([0.0; 3], None, p);
            }
            let part = parts[t as usize];
            for (d, spec) in decals.iter().enumerate() {
                if let Some(col) = spec.colour_at(part, p) {
                    return (col, Some(d), p);
                }
            }
            (palette[labels[t as usize] as usize], None, p)
        })
        .collect();
    let (ow, oh) = (camera.resolution[0] as usize, camera.resolution[1] as usize);
    let channels = 4 + nd;
    let inv = 1.0 / (ss * ss) as f32;
    let mut data = vec![0f32; ow * oh * channels];
    data.par_chunks_mut(ow * channels)
        .enumerate()
        .for_each(|(oy, row)| {
            for ox in 0..ow {
                let o = &mut row[ox * channels..(ox + 1) * channels];
                for sy in 0..ss {
                    for sx in 0..ss {
                        let i = (ox * ss + sx) + w * (oy * ss + sy);
                        let (rgb, decal, _) = &samples[i];
                        o[0] += rgb[0] * inv;
                        o[1] += rgb[1] * inv;
                        o[2] += rgb[2] * inv;
                        if raster.triangle[i] != NO_TRIANGLE {
                            o[3] += inv;
                        }
                        if let Some(d) = decal {
                            o[4 + d] += inv;
                        }
                    }
                }
            }
        });
    // One decal point per output pixel: the supersample nearest its centre.
    let mut decal_points = vec![(Vec::new(), Vec::new()); nd];
    for oy in 0..oh {
        for ox in 0..ow {
            let i = (ox * ss + ss / 2) + w * (oy * ss + ss / 2);
            if let (rgb, Some(d), p) = &samples[i] {
                decal_points[*d].0.push(p.to_array());
                decal_points[*d].1.push(*rgb);
            }
        }
    }
    Ok(CleanView {
        raster: Raster::new(ow, oh, channels, data)?,
        decal_points,
    })
}

/// A smooth random warp with zero mean displacement and `max |D| =
/// amplitude` over the pixel centres (the zero grid when amplitude is 0).
fn random_warp(
    rng: &mut ChaCha8Rng,
    n: usize,
    size: usize,
    amplitude: f32,
) -> Result<BsplineGrid<f32>> {
    let mut control: Vec<[f32; 2]> = (0..n * n)
        .map(|_| {
            [
                rng.random_range(-1.0f32..1.0),
                rng.random_range(-1.0f32..1.0),
            ]
        })
        .collect();
    // The bases sum to one, so removing the mean control point removes the
    // mean shift, which belongs to the camera, not to the warp.
    let mean = control
        .iter()
        .fold([0f64; 2], |m, c| [m[0] + c[0] as f64, m[1] + c[1] as f64]);
    let mean = [
        (mean[0] / (n * n) as f64) as f32,
        (mean[1] / (n * n) as f64) as f32,
    ];
    for c in control.iter_mut() {
        c[0] -= mean[0];
        c[1] -= mean[1];
    }
    let grid = BsplineGrid::new(n, size, size, control)?;
    let peak = grid
        .displacement()
        .iter()
        .map(|d| (d[0] * d[0] + d[1] * d[1]).sqrt())
        .fold(0f32, f32::max);
    if amplitude == 0.0 || peak <= 0.0 {
        return BsplineGrid::zeros(n, size, size);
    }
    let k = amplitude / peak;
    let control = grid.control.iter().map(|c| [c[0] * k, c[1] * k]).collect();
    BsplineGrid::new(n, size, size, control)
}

/// Draws the clean view through the warp: `drawing(q) = clean(r)` with
/// `r + D(r) = q` (module docs), solved by `r <- q - D(r)`.
fn distort(clean: &Raster<f32>, warp: &BsplineGrid<f32>) -> Result<Raster<f32>> {
    let (w, h, c) = (clean.width, clean.height, clean.channels);
    let field: Vec<f32> = warp
        .displacement()
        .iter()
        .flat_map(|d| [d[0], d[1]])
        .collect();
    let field = Raster::new(w, h, 2, field)?;
    let mut data = vec![0f32; w * h * c];
    data.par_chunks_mut(c).enumerate().for_each(|(i, out)| {
        let q = [(i % w) as f32 + 0.5, (i / w) as f32 + 0.5];
        let mut r = q;
        let mut d = [0f32; 2];
        for _ in 0..12 {
            sample_bilinear(&field, r[0], r[1], &mut d);
            r = [q[0] - d[0], q[1] - d[1]];
        }
        sample_bilinear(clean, r[0], r[1], out);
    });
    Raster::new(w, h, c, data)
}

fn jitter_colour(rng: &mut ChaCha8Rng, c: [f32; 3]) -> [f32; 3] {
    c.map(|v| (v + rng.random_range(-0.04f32..0.04)).clamp(0.0, 1.0))
}

/// The generator's colour for a truth colour: hue turned by 9 degrees in
/// CIELAB's (a, b) plane and 3 units lighter (a plausible texture error).
fn generator_colour(c: [f32; 3]) -> [f32; 3] {
    let [l, a, b] = srgb_to_lab(c);
    let (s, co) = 9f32.to_radians().sin_cos();
    let out = lab_to_srgb([(l + 3.0).min(100.0), co * a - s * b, s * a + co * b]);
    out.map(|v| v.clamp(0.0, 1.0))
}

/// Builds a synthetic model sheet with its ground truth (module docs).
/// Deterministic: the same spec gives the same sheet, bit for bit, on any
/// number of threads. Errors: an out-of-range spec field (named).
pub fn synthetic_sheet(spec: &SheetSpec) -> Result<SyntheticSheet> {
    spec.validate()?;
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed ^ 0x5EE7_5EE7_0003_0003);
    // Truth proportions vary a little with the seed; the base departs from
    // them by the example changes scaled by proportion_change.
    let mut vary = || rng.random_range(0.96f32..1.04);
    let truth_p = Proportions {
        head: vary(),
        limb_length: vary(),
        limb_thickness: vary(),
        torso_width: vary(),
    };
    let c = spec.proportion_change;
    let base_p = Proportions {
        head: truth_p.head * (1.0 + 0.12 * c),
        limb_length: truth_p.limb_length * (1.0 - 0.08 * c),
        limb_thickness: truth_p.limb_thickness * (1.0 + 0.15 * c),
        torso_width: truth_p.torso_width * (1.0 + 0.10 * c),
    };
    let reference = [
        [0.96, 0.80, 0.68], // skin
        [0.55, 0.33, 0.17], // hair
        [0.25, 0.45, 0.82], // shirt
        [0.45, 0.38, 0.62], // trousers
        [0.86, 0.25, 0.20], // shoes
    ];
    let palette: Vec<[f32; 3]> = reference
        .iter()
        .map(|&c| jitter_colour(&mut rng, c))
        .collect();

    let (truth_parts, anchors) = figure(&truth_p);
    let (truth, labels, parts) = tessellate(&truth_parts, 48, 24)?;
    let (base_parts, _) = figure(&base_p);
    let (base, _, _) = tessellate(&base_parts, 16, 8)?;

    let bvh = Bvh::build(&truth);
    let base_colours = bvh
        .closest_points(&base.positions)?
        .iter()
        .map(|hit| generator_colour(palette[labels[hit.triangle as usize] as usize]))
        .collect();

    let yaws = turnaround_yaws(spec.views);
    let decals = decal_specs(&anchors, &yaws);
    let (lo, hi) = truth.bounds();
    let height = (hi.z - lo.z) as f64;
    let base_scale = 1.2 * height;
    let centre = [0.0, 0.0, (lo.z + hi.z) as f64 * 0.5];
    let res = spec.resolution;
    let size = res as usize;
    let j = spec.camera_jitter as f64;

    let mut views = Vec::with_capacity(spec.views);
    let mut cameras = Vec::with_capacity(spec.views);
    let mut warps = Vec::with_capacity(spec.views);
    let mut decal_masks: Vec<Option<DecalMask>> = vec![None; decals.len()];
    let mut true_decals: Vec<Option<TrueDecal>> = vec![None; decals.len()];
    for (k, &yaw) in yaws.iter().enumerate() {
        let scale = base_scale * (1.0 + j * rng.random_range(-0.04..0.04));
        let (dx, dz) = (
            j * rng.random_range(-0.03..0.03) * base_scale,
            j * rng.random_range(-0.03..0.03) * base_scale,
        );
        let (s, co) = yaw.to_radians().sin_cos();
        let target = [centre[0] + dx * co, centre[1] + dx * s, centre[2] + dz];
        let camera = Camera::model_sheet(yaw, target, 10.0, scale, [res, res]);
        let here: Vec<(usize, &DecalSpec)> = decals
            .iter()
            .enumerate()
            .filter(|(_, d)| d.view == k)
            .collect();
        let here_specs: Vec<&DecalSpec> = here.iter().map(|(_, d)| *d).collect();
        let clean = render_clean(
            &truth,
            &labels,
            &parts,
            &palette,
            &camera,
            spec.supersample as usize,
            spec.line_width_px,
            &here_specs,
        )?;
        let warp = random_warp(&mut rng, spec.warp_grid, size, spec.warp_amplitude_px)?;
        let drawn = distort(&clean.raster, &warp)?;
        let ch = drawn.channels;
        let mask_data: Vec<u8> = drawn.data.chunks(ch).map(|p| (p[3] > 0.5) as u8).collect();
        let image_data: Vec<[f32; 4]> = drawn
            .data
            .chunks(ch)
            .zip(&mask_data)
            .map(|(p, &m)| {
                [
                    p[0].clamp(0.0, 1.0),
                    p[1].clamp(0.0, 1.0),
                    p[2].clamp(0.0, 1.0),
                    m as f32,
                ]
            })
            .collect();
        for (slot, (di, d)) in here.iter().enumerate() {
            let margin = (size / 40).max(3);
            let mut bbox: Option<[usize; 4]> = None;
            for (i, p) in drawn.data.chunks(ch).enumerate() {
                if p[4 + slot] > 0.25 {
                    let (x, y) = (i % size, i / size);
                    bbox = Some(match bbox {
                        None => [x, y, x, y],
                        Some(b) => [b[0].min(x), b[1].min(y), b[2].max(x), b[3].max(y)],
                    });
                }
            }
            let b = bbox.ok_or_else(|| {
                Error::numerical(format!(
                    "decal '{}' is not visible in view {k} (yaw {yaw}); the figure or the camera is off",
                    d.name
                ))
            })?;
            let (x0, y0) = (b[0].saturating_sub(margin), b[1].saturating_sub(margin));
            let (x1, y1) = ((b[2] + margin).min(size - 1), (b[3] + margin).min(size - 1));
            let data = (0..size * size)
                .map(|i| {
                    let (x, y) = (i % size, i / size);
                    (x0 <= x && x <= x1 && y0 <= y && y <= y1) as u8
                })
                .collect();
            decal_masks[*di] = Some(DecalMask {
                view: k,
                mask: Mask::new(size, size, data)?,
            });
            let (points, point_colours) = clean.decal_points[slot].clone();
            true_decals[*di] = Some(TrueDecal {
                view: k,
                name: d.name.to_string(),
                points,
                colour: d.ink,
                point_colours,
            });
        }
        views.push(SheetView {
            image: Image::new(size, size, image_data)?,
            mask: Mask::new(size, size, mask_data)?,
            yaw_deg: yaw,
        });
        cameras.push(camera);
        warps.push(warp);
    }
    let decal_masks = decal_masks
        .into_iter()
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| Error::numerical("a decal was assigned to no view"))?;
    let true_decals = true_decals
        .into_iter()
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| Error::numerical("a decal was assigned to no view"))?;
    Ok(SyntheticSheet {
        truth,
        truth_face_labels: labels,
        truth_face_parts: parts,
        truth_palette: palette,
        base,
        base_colours,
        views,
        true_cameras: cameras,
        true_warps: warps,
        decal_masks,
        true_decals,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use limber_core::image::warp_image;
    use limber_core::pipeline::model_sheet::metrics::{
        rendered_silhouette, silhouette_iou, warp_mask,
    };

    fn small(views: usize, seed: u64) -> SheetSpec {
        SheetSpec {
            supersample: 2,
            ..SheetSpec::at_resolution(views, 160, seed)
        }
    }

    /// Truth label per output pixel of view `k` (BACKGROUND outside).
    fn label_map(s: &SyntheticSheet, k: usize) -> Vec<u32> {
        let view = s.true_cameras[k].view().unwrap();
        let pts: Vec<[f32; 3]> = s.truth.positions.iter().map(|p| p.to_array()).collect();
        let r = rasterize(
            &view.project::<f32>(&pts).unwrap().screen,
            &s.truth.triangles,
        )
        .unwrap();
        r.triangle
            .iter()
            .map(|&t| {
                if t == NO_TRIANGLE {
                    BACKGROUND
                } else {
                    s.truth_face_labels[t as usize]
                }
            })
            .collect()
    }

    #[test]
    fn sheet_is_deterministic_and_seeded() {
        let a = synthetic_sheet(&small(3, 5)).unwrap();
        let b = synthetic_sheet(&small(3, 5)).unwrap();
        assert_eq!(a.views.len(), 3);
        for (x, y) in a.views.iter().zip(&b.views) {
            assert_eq!(x.image, y.image);
            assert_eq!(x.mask, y.mask);
        }
        assert_eq!(a.true_warps, b.true_warps);
        assert_eq!(a.true_cameras, b.true_cameras);
        assert_eq!(a.true_decals, b.true_decals);
        assert_eq!(a.base, b.base);
        assert_eq!(a.base_colours, b.base_colours);
        let c = synthetic_sheet(&small(3, 6)).unwrap();
        assert_ne!(a.views[0].image, c.views[0].image);
        assert_eq!(
            a.views.iter().map(|v| v.yaw_deg).collect::<Vec<_>>(),
            vec![0.0, 90.0, 180.0]
        );
        assert_eq!(turnaround_yaws(8)[1], 45.0);
    }

    #[test]
    fn masks_warps_palette_and_lines_match_the_truth() {
        let spec = small(4, 1);
        let s = synthetic_sheet(&spec).unwrap();
        let amp = spec.warp_amplitude_px;
        for (k, v) in s.views.iter().enumerate() {
            // The warp's peak displacement is the requested amplitude.
            let d = s.true_warps[k].displacement();
            let mags: Vec<f32> = d
                .iter()
                .map(|d| (d[0] * d[0] + d[1] * d[1]).sqrt())
                .collect();
            let peak = mags.iter().cloned().fold(0.0, f32::max);
            let mean = mags.iter().sum::<f32>() / mags.len() as f32;
            assert!(
                (peak - amp).abs() < 1e-3 * amp,
                "view {k}: peak {peak} vs {amp}"
            );
            assert!(mean > 0.2 * amp && mean < amp, "view {k}: mean {mean}");
            // Undoing the warp (Eq. 7) gives back the true silhouette; the
            // drawing's own mask is visibly off it.
            let truth_sil =
                rendered_silhouette(&s.truth.positions, &s.truth.triangles, &s.true_cameras[k])
                    .unwrap();
            let unwarped = warp_mask(&v.mask, &s.true_warps[k]).unwrap();
            let iou_back = silhouette_iou(&unwarped, &truth_sil).unwrap();
            let iou_drawn = silhouette_iou(&v.mask, &truth_sil).unwrap();
            eprintln!("view {k}: IoU drawn mask {iou_drawn:.4}, unwarped {iou_back:.4}; |D| mean {mean:.2} peak {peak:.2}");
            assert!(iou_back > 0.95, "view {k}: unwarped IoU {iou_back}");
            assert!(
                iou_drawn < iou_back - 0.03,
                "view {k}: {iou_drawn} vs {iou_back}"
            );
            // Mask = alpha; white outside.
            for (p, &m) in v.image.data.iter().zip(&v.mask.data) {
                assert_eq!(p[3], m as f32);
            }
            // Every palette colour appears flat in every drawing.
            for (l, &c) in s.truth_palette.iter().enumerate() {
                let lab = srgb_to_lab(c);
                let hits = v
                    .image
                    .data
                    .iter()
                    .filter(|p| {
                        limber_core::image::delta_e76(srgb_to_lab([p[0], p[1], p[2]]), lab) < 1.0
                    })
                    .count();
                assert!(
                    hits >= 3,
                    "view {k}: palette colour {l} appears {hits} times"
                );
            }
            // Lines: truth label boundaries are dark once the warp is undone.
            let labels = label_map(&s, k);
            let w = v.image.width;
            let raster = v.image.to_raster::<f32>();
            let (back, _) = warp_image(&raster, &s.true_warps[k]).unwrap();
            let lum = |i: usize| {
                let p = &back.data[i * 4..i * 4 + 3];
                (p[0] + p[1] + p[2]) / 3.0
            };
            let (mut on, mut dark) = (0, 0);
            for i in 0..labels.len() {
                let (x, y) = (i % w, i / w);
                if labels[i] == BACKGROUND || x == 0 || x + 1 >= w {
                    continue;
                }
                if labels[i - 1] != BACKGROUND && labels[i - 1] != labels[i] {
                    on += 1;
                    dark += (lum(i) < 0.45) as usize;
                }
                let _ = y;
            }
            assert!(on > 10, "view {k}: only {on} boundary pixels");
            assert!(
                dark as f64 > 0.8 * on as f64,
                "view {k}: {dark} of {on} label-boundary pixels are dark"
            );
            let inside_dark = v
                .image
                .data
                .iter()
                .zip(&v.mask.data)
                .filter(|(p, &m)| m == 1 && (p[0] + p[1] + p[2]) / 3.0 < 0.3)
                .count();
            assert!(
                (inside_dark as f64) < 0.5 * v.mask.count() as f64,
                "view {k}: {inside_dark} dark of {}",
                v.mask.count()
            );
        }
    }

    #[test]
    fn decals_lie_on_the_truth_surface_inside_their_masks() {
        let s = synthetic_sheet(&SheetSpec {
            supersample: 2,
            ..SheetSpec::at_resolution(4, 224, 2)
        })
        .unwrap();
        assert_eq!(s.true_decals.len(), 3);
        assert_eq!(s.decal_masks.len(), 3);
        let bvh = Bvh::build(&s.truth);
        for (d, m) in s.true_decals.iter().zip(&s.decal_masks) {
            assert_eq!(d.view, m.view);
            assert_eq!(d.points.len(), d.point_colours.len());
            assert!(d.points.len() >= 5, "{}: {} points", d.name, d.points.len());
            for p in &d.points {
                let hit = bvh.closest_point(Vec3::from_array(*p));
                assert!(
                    hit.distance < 1e-4,
                    "{}: {} off the surface",
                    d.name,
                    hit.distance
                );
                let expect_part = if d.name == "back_star" {
                    PART_TORSO
                } else {
                    PART_HEAD
                };
                assert_eq!(s.truth_face_parts[hit.triangle as usize], expect_part);
                if d.name == "back_star" {
                    assert!(p[1] > 0.0, "star on the back");
                } else {
                    assert!(p[1] < 0.0, "eyes on the front");
                }
            }
            // The decal's ink shows in its drawing, inside its coarse mask.
            let v = &s.views[d.view];
            let ink = srgb_to_lab(d.colour);
            let (mut inside, mut outside) = (0, 0);
            for (p, &mm) in v.image.data.iter().zip(&m.mask.data) {
                if limber_core::image::delta_e76(srgb_to_lab([p[0], p[1], p[2]]), ink) < 8.0 {
                    if mm == 1 {
                        inside += 1;
                    } else {
                        outside += 1;
                    }
                }
            }
            eprintln!("{}: view {}, {} points, {inside} ink pixels in mask, {outside} outside, mask {} px", d.name, d.view, d.points.len(), m.mask.count());
            assert!(inside >= 3, "{}: {inside} ink pixels in its mask", d.name);
            if d.name == "back_star" {
                assert_eq!(outside, 0, "star ink outside its mask");
            }
            assert!(
                m.mask.count() < v.mask.count() / 4,
                "{} mask is coarse but local",
                d.name
            );
        }
        assert_eq!(s.true_decals[2].view, 2, "star in the back view (yaw 180)");
    }

    #[test]
    fn base_mesh_differs_in_proportions_detail_and_colour() {
        let s = synthetic_sheet(&small(3, 3)).unwrap();
        assert!(s.base.triangle_count() * 5 < s.truth.triangle_count());
        assert_eq!(s.base_colours.len(), s.base.vertex_count());
        let (tl, th) = s.truth.bounds();
        let (bl, bh) = s.base.bounds();
        assert!(
            ((bh.z - bl.z) - (th.z - tl.z)).abs() > 0.01,
            "heights differ"
        );
        // Shells come in the same order with equal vertex counts per mesh:
        // the base's head is about 12 % wider, its torso 10 %.
        let extent_x = |m: &TriMesh, part: usize| {
            let per = m.vertex_count() / PART_NAMES.len();
            let xs = m.positions[part * per..(part + 1) * per]
                .iter()
                .map(|p| p.x);
            xs.clone().fold(f32::MIN, f32::max) - xs.fold(f32::MAX, f32::min)
        };
        let head = extent_x(&s.base, PART_HEAD as usize) / extent_x(&s.truth, PART_HEAD as usize);
        let torso =
            extent_x(&s.base, PART_TORSO as usize) / extent_x(&s.truth, PART_TORSO as usize);
        assert!((1.09..1.15).contains(&head), "head ratio {head}");
        assert!((1.07..1.13).contains(&torso), "torso ratio {torso}");
        // Same character: base vertices stay near the truth surface.
        let bvh0 = Bvh::build(&s.truth);
        let gap = s
            .base
            .positions
            .iter()
            .map(|p| bvh0.closest_point(*p).distance)
            .sum::<f32>()
            / s.base.vertex_count() as f32;
        assert!(
            gap > 0.003 && gap < 0.05,
            "mean base-to-truth distance {gap}"
        );
        // Colours are near but not equal to their truth label colour.
        let bvh = Bvh::build(&s.truth);
        let mut de = Vec::new();
        for (p, c) in s.base.positions.iter().zip(&s.base_colours) {
            let hit = bvh.closest_point(*p);
            let truth_c = s.truth_palette[s.truth_face_labels[hit.triangle as usize] as usize];
            de.push(limber_core::image::delta_e76(
                srgb_to_lab(*c),
                srgb_to_lab(truth_c),
            ));
        }
        let mean = de.iter().sum::<f32>() / de.len() as f32;
        eprintln!("base: head x{head:.3}, torso x{torso:.3}, gap {gap:.4} m, colour dE {mean:.2}");
        assert!(mean > 2.0 && mean < 15.0, "mean delta E {mean}");
        // The truth is a set of closed shells: every edge has two faces.
        let topo = limber_core::mesh::Topology::build(&s.truth);
        assert!(topo.boundary_edges().is_empty());
        assert!(topo.non_manifold_edges().is_empty());
    }

    #[test]
    fn bad_specs_are_named() {
        for (spec, word) in [
            (
                SheetSpec {
                    views: 2,
                    ..Default::default()
                },
                "views",
            ),
            (
                SheetSpec {
                    resolution: 8,
                    ..Default::default()
                },
                "resolution",
            ),
            (
                SheetSpec {
                    warp_amplitude_px: f32::NAN,
                    ..Default::default()
                },
                "warp_amplitude_px",
            ),
            (
                SheetSpec {
                    line_width_px: 0.0,
                    ..Default::default()
                },
                "line_width_px",
            ),
            (
                SheetSpec {
                    warp_grid: 3,
                    ..Default::default()
                },
                "warp_grid",
            ),
        ] {
            let e = synthetic_sheet(&spec).unwrap_err();
            assert!(e.to_string().contains(word), "{e}");
        }
    }
}
