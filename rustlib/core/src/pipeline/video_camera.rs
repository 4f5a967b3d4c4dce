//! Estimating the fixed camera of a video from its first mask, shared by the
//! video pipelines (animate from video, issue 14 item 1: "search azimuth,
//! elevation and distance for the rendered static mesh against frame 0's
//! mask, then refine", as SFG does after V2M4; motion transfer, issue 15
//! item 1; rig from a video without `--camera`).
//!
//! The camera is a level perspective camera (no roll: footage is shot with
//! a level horizon far more often than not, and roll is the one angle a
//! silhouette pins down least) with a given lens, looking at a target point
//! from an azimuth `a` about world +Z (0: on -Y looking along +Y, Blender's
//! front view; 90: on +X) and an elevation `e` above the horizon, at a
//! distance `d`:
//!
//! ```text
//! eye = target + d (sin a cos e, -cos a cos e, sin e)
//! ```
//!
//! The search, all in hard silhouettes (coverage of pixel centres) scored by
//! IoU against the mask:
//!
//! 1. A grid of azimuths and elevations, rendered at a reduced resolution
//!    (`search_side_px`). At each, the distance and the target are solved
//!    in closed form twice (distance from the ratio of the rendered and the
//!    masked silhouette's extent, the target from the offset of their
//!    centroids moved into the image plane), then scored.
//! 2. Coordinate descent from the best grid point over azimuth, elevation,
//!    log distance and the two image-plane target offsets, halving the steps
//!    when no move improves the IoU.
//! 3. The same descent at the full resolution with the final steps.
//!
//! Silhouettes cannot tell a view from its mirror image through the
//! mesh's symmetry plane (a character seen from the front and from the back
//! cast the same silhouette under orthographic projection, nearly the same
//! under perspective). The estimate reports the best grid point at least
//! 45 degrees of azimuth away from the winner with its IoU, and flags the
//! estimate as ambiguous when it comes within [`AMBIGUITY_IOU`] of the
//! winner's, so a pipeline can say so or break the tie with colour.
//!
//! Deterministic: a fixed grid, a fixed move order, ties broken by the
//! first candidate; renders are thread-count independent.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::render::camera::{Camera, CameraKind, SensorFit};
use crate::render::raster::{rasterize, NO_TRIANGLE};

/// A runner-up this close to the winner's IoU makes the estimate ambiguous.
pub const AMBIGUITY_IOU: f64 = 0.02;
/// Grid points the coarse descent starts from (the best, then the next
/// best that are not neighbours of one already taken).
const DESCENT_STARTS: usize = 4;

/// Settings of [`estimate_camera`]. Every default is this crate's choice
/// (the paper only says "search azimuth, elevation and distance").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraSearch {
    /// Azimuths of the grid, evenly spaced over the full turn. Default 24
    /// (15 degrees apart: a limb's silhouette changes a lot over 15 degrees,
    /// so the descent starts in the right basin).
    pub azimuth_steps: usize,
    /// Elevations of the grid in degrees, each in (-80, 80). Default -15 to
    /// 60 in 15 degree steps (footage looks at a character from about eye
    /// height or above far more often than from below).
    pub elevations_deg: Vec<f64>,
    /// Longer side of the images the grid and the first descent render.
    /// Default 128 px: silhouettes of limbs stay a few pixels wide, and a
    /// render costs a small fraction of a full-size one.
    pub search_side_px: usize,
    /// Most descent moves from each start and at full resolution. Default
    /// 400 (20 or more rounds of the 10 moves, enough to halve every step
    /// five times with moves to spare).
    pub max_moves: usize,
    /// The lens of the estimated camera (Blender's defaults: 50 mm on a
    /// 36 mm sensor, fit AUTO). Footage of unknown lens is usually close to
    /// "normal"; focal length and distance trade off in a silhouette, so
    /// the distance absorbs a wrong guess.
    pub lens_mm: f64,
    pub sensor_width_mm: f64,
}

impl Default for CameraSearch {
    fn default() -> Self {
        Self {
            azimuth_steps: 24,
            elevations_deg: vec![-15.0, 0.0, 15.0, 30.0, 45.0, 60.0],
            search_side_px: 128,
            max_moves: 400,
            lens_mm: 50.0,
            sensor_width_mm: 36.0,
        }
    }
}

/// A camera the search found, with how well it explains the mask.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraEstimate {
    pub camera: Camera,
    pub azimuth_deg: f64,
    pub elevation_deg: f64,
    pub distance: f64,
    pub target: [f64; 3],
    /// IoU of the mesh's silhouette through `camera` against the mask at
    /// the full resolution.
    pub iou: f64,
    /// The best grid point at least 45 degrees of azimuth from the winner:
    /// `(azimuth_deg, elevation_deg, iou)` at the search resolution.
    pub runner_up: Option<(f64, f64, f64)>,
    /// Whether the runner-up comes within [`AMBIGUITY_IOU`] of the winner.
    pub ambiguous: bool,
    /// Silhouettes rendered.
    pub renders: usize,
}

impl CameraEstimate {
    /// The warning to give the user when the estimate is
    /// [`ambiguous`](Self::ambiguous) (its mirror view explains the mask
    /// almost as well), ending with `advice` (what to do about it), else
    /// None.
    pub fn ambiguity_warning(&self, advice: &str) -> Option<String> {
        self.ambiguous.then(|| {
            format!(
                "the estimated camera (azimuth {:.0}, elevation {:.0} degrees) is ambiguous: a view from azimuth {:.0} explains the first mask almost as well; {advice}",
                self.azimuth_deg,
                self.elevation_deg,
                self.runner_up.map_or(f64::NAN, |r| r.0)
            )
        })
    }
}

/// One point of the search space.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pose {
    azimuth: f64,
    elevation: f64,
    distance: f64,
    target: [f64; 3],
}

impl Pose {
    /// The camera's axes in world space (x right, y up, z backwards).
    fn axes(&self) -> [[f64; 3]; 3] {
        let (sa, ca) = self.azimuth.to_radians().sin_cos();
        let (se, ce) = self.elevation.to_radians().sin_cos();
        let z = [sa * ce, -ca * ce, se];
        // x = normalise(up x z) with up = +Z: (-z.y, z.x, 0) / |..| = (ca, sa, 0).
        let x = [ca, sa, 0.0];
        let y = [
            z[1] * x[2] - z[2] * x[1],
            z[2] * x[0] - z[0] * x[2],
            z[0] * x[1] - z[1] * x[0],
        ];
        [x, y, z]
    }

    fn camera(&self, lens: &CameraSearch, resolution: [u32; 2]) -> Camera {
        let [x, y, z] = self.axes();
        let eye = [0, 1, 2].map(|i| self.target[i] + self.distance * z[i]);
        let mut m = [[0.0; 4]; 4];
        for r in 0..3 {
            m[r] = [x[r], y[r], z[r], eye[r]];
        }
        m[3] = [0.0, 0.0, 0.0, 1.0];
        Camera {
            kind: CameraKind::Perspective,
            lens_mm: lens.lens_mm,
            sensor_width_mm: lens.sensor_width_mm,
            sensor_height_mm: 24.0,
            sensor_fit: SensorFit::Auto,
            ortho_scale: None,
            resolution,
            world_from_camera: m,
            clip_start: (self.distance * 1e-3).min(0.1),
            fps: None,
        }
    }

    /// The pose with the target moved by `(dx, dy)` pixels of a camera
    /// whose focal length is `focal_px` (image x right, y down).
    fn shifted(&self, dx: f64, dy: f64, focal_px: f64) -> Pose {
        let [x, y, _] = self.axes();
        let k = self.distance / focal_px;
        let mut p = *self;
        // Moving the camera (with its target) by -dx along x moves the image
        // of the mesh by +dx; image y points down, camera y up.
        for i in 0..3 {
            p.target[i] += k * (-dx * x[i] + dy * y[i]);
        }
        p
    }
}

/// A mask at some resolution with what the closed-form steps need.
struct Target {
    width: usize,
    height: usize,
    set: Vec<bool>,
    /// Centroid (pixels) and the larger side of the bounding box.
    centroid: [f64; 2],
    extent: f64,
}

fn silhouette_stats(width: usize, set: &[bool]) -> Option<([f64; 2], f64)> {
    let (mut n, mut sx, mut sy) = (0usize, 0.0, 0.0);
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for (p, _) in set.iter().enumerate().filter(|(_, s)| **s) {
        let (x, y) = (p % width, p / width);
        n += 1;
        sx += x as f64 + 0.5;
        sy += y as f64 + 0.5;
        x0 = x0.min(x);
        y0 = y0.min(y);
        x1 = x1.max(x);
        y1 = y1.max(y);
    }
    (n > 0).then(|| {
        let extent = ((x1 - x0 + 1).max(y1 - y0 + 1)) as f64;
        ([sx / n as f64, sy / n as f64], extent)
    })
}

impl Target {
    fn new(width: usize, height: usize, set: Vec<bool>) -> Result<Self> {
        let (centroid, extent) = silhouette_stats(width, &set).ok_or_else(|| {
            Error::input("the first frame's mask is empty: nothing to estimate the camera from")
        })?;
        Ok(Self {
            width,
            height,
            set,
            centroid,
            extent,
        })
    }

    /// The mask box-averaged by an integer factor, thresholded at one half.
    fn reduced(&self, factor: usize) -> Result<Self> {
        if factor <= 1 {
            return Target::new(self.width, self.height, self.set.clone());
        }
        let (w, h) = (self.width / factor, self.height / factor);
        let mut set = vec![false; w * h];
        for (p, s) in set.iter_mut().enumerate() {
            let (bx, by) = (p % w * factor, p / w * factor);
            let mut on = 0;
            for y in by..by + factor {
                for x in bx..bx + factor {
                    on += usize::from(self.set[x + self.width * y]);
                }
            }
            *s = 2 * on >= factor * factor;
        }
        Target::new(w, h, set)
    }
}

/// The mesh to fit, in world space.
struct Subject<'a> {
    positions: &'a [[f64; 3]],
    triangles: &'a [[u32; 3]],
    centre: [f64; 3],
    radius: f64,
}

struct Search<'a> {
    subject: Subject<'a>,
    lens: &'a CameraSearch,
    renders: usize,
}

impl Search<'_> {
    /// The silhouette (pixel centres covered) of the subject through `pose`.
    fn silhouette(&mut self, pose: &Pose, target: &Target) -> Result<Vec<bool>> {
        self.renders += 1;
        let camera = pose.camera(self.lens, [target.width as u32, target.height as u32]);
        let view = camera.view()?;
        let screen = view.project(self.subject.positions)?.screen;
        let raster = rasterize(&screen, self.subject.triangles)?;
        Ok(raster.triangle.iter().map(|&t| t != NO_TRIANGLE).collect())
    }

    fn focal_px(&self, target: &Target) -> Result<f64> {
        let pose = Pose {
            azimuth: 0.0,
            elevation: 0.0,
            distance: 1.0,
            target: [0.0; 3],
        };
        Ok(pose
            .camera(self.lens, [target.width as u32, target.height as u32])
            .view()?
            .px_per_unit)
    }

    fn score(&mut self, pose: &Pose, target: &Target) -> Result<f64> {
        let s = self.silhouette(pose, target)?;
        Ok(iou(&s, &target.set))
    }

    /// Distance and target solved in closed form for a direction (module
    /// docs, step 1), then scored.
    fn place(&mut self, azimuth: f64, elevation: f64, target: &Target) -> Result<(Pose, f64)> {
        let focal = self.focal_px(target)?;
        // The bounding sphere fills the mask's extent at this distance.
        let mut pose = Pose {
            azimuth,
            elevation,
            distance: (focal * 2.0 * self.subject.radius / target.extent)
                .max(self.subject.radius * 1.05),
            target: self.subject.centre,
        };
        for _ in 0..2 {
            let s = self.silhouette(&pose, target)?;
            let Some((centroid, extent)) = silhouette_stats(target.width, &s) else {
                break;
            };
            pose.distance =
                (pose.distance * extent / target.extent).max(self.subject.radius * 1.05);
            // The image of the centroid offset shrinks with the new distance.
            let k = extent / target.extent;
            pose = pose.shifted(
                (target.centroid[0] - centroid[0]) * k,
                (target.centroid[1] - centroid[1]) * k,
                focal,
            );
        }
        let score = self.score(&pose, target)?;
        Ok((pose, score))
    }

    /// Coordinate descent (module docs, step 2) from `start` with the given
    /// initial steps; returns the pose, its IoU and the final steps.
    fn descend(
        &mut self,
        start: (Pose, f64),
        mut steps: [f64; 4],
        target: &Target,
    ) -> Result<((Pose, f64), [f64; 4])> {
        let focal = self.focal_px(target)?;
        let (mut best, mut best_iou) = start;
        let mut moves = 0;
        // Steps: azimuth and elevation (degrees), log distance, shift (px).
        while moves < self.lens.max_moves && steps[0] > 0.1 {
            let mut improved = false;
            for axis in 0..5 {
                for sign in [1.0, -1.0] {
                    let mut p = best;
                    match axis {
                        0 => p.azimuth += sign * steps[0],
                        1 => p.elevation = (p.elevation + sign * steps[1]).clamp(-80.0, 80.0),
                        2 => p.distance *= (sign * steps[2]).exp(),
                        3 => p = p.shifted(sign * steps[3], 0.0, focal),
                        _ => p = p.shifted(0.0, sign * steps[3], focal),
                    }
                    if p.distance <= self.subject.radius * 1.01 {
                        continue;
                    }
                    moves += 1;
                    let s = self.score(&p, target)?;
                    if s > best_iou {
                        best = p;
                        best_iou = s;
                        improved = true;
                    }
                }
            }
            if !improved {
                steps = steps.map(|s| s * 0.5);
            }
        }
        best.azimuth = best.azimuth.rem_euclid(360.0);
        Ok(((best, best_iou), steps))
    }
}

fn iou(a: &[bool], b: &[bool]) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (&a, &b) in a.iter().zip(b) {
        inter += usize::from(a && b);
        union += usize::from(a || b);
    }
    if union == 0 {
        0.0
    } else {
        inter as f64 / union as f64
    }
}

fn azimuth_gap(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}

/// Estimates the camera that sees `positions` / `triangles` (world space)
/// as `mask` (`width * height` coverage values, row 0 at the top; set where
/// > 0.5). See the module docs for the model and the search.
///
/// Errors ([`Error::Input`], before any render): an empty mask, a mask of
/// the wrong size, a mesh with no triangles or an index out of range,
/// non-finite positions, a search with no grid. An estimate whose IoU is
/// low is returned as such: the caller judges it.
pub fn estimate_camera(
    positions: &[[f64; 3]],
    triangles: &[[u32; 3]],
    mask: &[f32],
    width: usize,
    height: usize,
    search: &CameraSearch,
) -> Result<CameraEstimate> {
    if triangles.is_empty() {
        return Err(Error::input(
            "the mesh has no faces to estimate a camera from",
        ));
    }
    if let Some(t) = triangles
        .iter()
        .position(|t| t.iter().any(|&i| i as usize >= positions.len()))
    {
        return Err(Error::input(format!(
            "triangle {t} references a vertex beyond the mesh's {}",
            positions.len()
        )));
    }
    if positions.iter().flatten().any(|v| !v.is_finite()) {
        return Err(Error::input("the mesh has a NaN or infinite coordinate"));
    }
    if width == 0 || height == 0 || mask.len() != width * height {
        return Err(Error::input(format!(
            "the mask has {} values for {width}x{height} pixels",
            mask.len()
        )));
    }
    if search.azimuth_steps == 0
        || search.elevations_deg.is_empty()
        || search
            .elevations_deg
            .iter()
            .any(|e| !(e.is_finite() && e.abs() < 80.0))
    {
        return Err(Error::input(
            "the camera search needs at least one azimuth and elevations in (-80, 80) degrees",
        ));
    }
    if !(search.lens_mm > 0.0 && search.sensor_width_mm > 0.0 && search.search_side_px >= 16) {
        return Err(Error::input(
            "the camera search needs a positive lens and sensor and a search side of 16 px or more",
        ));
    }
    let full = Target::new(width, height, mask.iter().map(|&m| m > 0.5).collect())?;
    let factor = width.max(height).div_ceil(search.search_side_px).max(1);
    let small = full.reduced(factor)?;

    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in positions {
        for i in 0..3 {
            lo[i] = lo[i].min(p[i]);
            hi[i] = hi[i].max(p[i]);
        }
    }
    let centre = [0, 1, 2].map(|i| 0.5 * (lo[i] + hi[i]));
    let radius = positions
        .iter()
        .map(|p| {
            (0..3)
                .map(|i| (p[i] - centre[i]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .fold(0.0, f64::max);
    if radius <= 0.0 {
        return Err(Error::input(
            "the mesh has no extent: every vertex is at one point",
        ));
    }
    let mut s = Search {
        subject: Subject {
            positions,
            triangles,
            centre,
            radius,
        },
        lens: search,
        renders: 0,
    };

    let mut grid = Vec::new();
    for k in 0..search.azimuth_steps {
        let azimuth = 360.0 * k as f64 / search.azimuth_steps as f64;
        for &elevation in &search.elevations_deg {
            grid.push(s.place(azimuth, elevation, &small)?);
        }
    }
    // The first of equal scores wins (grid order).
    let best = grid
        .iter()
        .copied()
        .fold(None::<(Pose, f64)>, |acc, c| match acc {
            Some(a) if a.1 >= c.1 => Some(a),
            _ => Some(c),
        })
        .ok_or_else(|| Error::input("the camera search grid is empty"))?;
    let azimuth_step = 360.0 / search.azimuth_steps as f64;
    // Descend from the best few grid points in different directions (the
    // silhouette's IoU has local optima a grid step apart); the best wins.
    let mut ranked: Vec<(Pose, f64)> = grid.clone();
    ranked.sort_by(|a, b| b.1.total_cmp(&a.1));
    let mut starts: Vec<(Pose, f64)> = vec![best];
    for c in ranked {
        if starts.len() >= DESCENT_STARTS {
            break;
        }
        if starts.iter().all(|s| {
            azimuth_gap(s.0.azimuth, c.0.azimuth) > azimuth_step * 1.5
                || (s.0.elevation - c.0.elevation).abs() > 1.0
        }) {
            starts.push(c);
        }
    }
    let mut coarse_best: Option<((Pose, f64), [f64; 4])> = None;
    for start in starts {
        let found = s.descend(start, [azimuth_step / 2.0, 7.5, 0.1, 2.0], &small)?;
        if coarse_best.as_ref().is_none_or(|b| found.0 .1 > b.0 .1) {
            coarse_best = Some(found);
        }
    }
    let (coarse, steps) =
        coarse_best.ok_or_else(|| Error::input("the camera search grid is empty"))?;
    // The same pose scored at full size; pixel shifts scale with the image.
    let fine_start = (coarse.0, s.score(&coarse.0, &full)?);
    let fine_steps = [steps[0], steps[1], steps[2], steps[3] * factor as f64];
    let ((pose, full_iou), _) = s.descend(fine_start, fine_steps.map(|v| v.max(0.25)), &full)?;
    let runner_up = grid
        .iter()
        .filter(|(p, _)| azimuth_gap(p.azimuth, pose.azimuth) >= 45.0)
        .fold(None::<(Pose, f64)>, |acc, &c| match acc {
            Some(a) if a.1 >= c.1 => Some(a),
            _ => Some(c),
        })
        .map(|(p, iou)| (p.azimuth, p.elevation, iou));
    let ambiguous = runner_up.is_some_and(|(_, _, r)| r + AMBIGUITY_IOU >= coarse.1);
    Ok(CameraEstimate {
        camera: pose.camera(search, [width as u32, height as u32]),
        azimuth_deg: pose.azimuth,
        elevation_deg: pose.elevation,
        distance: pose.distance,
        target: pose.target,
        iou: full_iou,
        runner_up,
        ambiguous,
        renders: s.renders,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An asymmetric figure: a body box, a long arm box on its +X side, a
    /// short leg box low on -X and a nose box sticking out towards -Y, so
    /// no two views from different sides cast the same silhouette.
    fn figure() -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let boxes = [
            ([-0.3, -0.2, 0.0], [0.3, 0.2, 1.2]),
            ([0.3, -0.08, 0.9], [1.1, 0.08, 1.05]),
            ([-0.55, -0.1, 0.0], [-0.3, 0.1, 0.35]),
            ([-0.05, -0.45, 0.95], [0.05, -0.2, 1.05]),
        ];
        let mut p = Vec::new();
        let mut t = Vec::new();
        for (lo, hi) in boxes {
            let base = p.len() as u32;
            for k in 0..8 {
                p.push([
                    if k & 1 == 0 { lo[0] } else { hi[0] },
                    if k & 2 == 0 { lo[1] } else { hi[1] },
                    if k & 4 == 0 { lo[2] } else { hi[2] },
                ]);
            }
            for f in [
                [0, 2, 3, 1],
                [4, 5, 7, 6],
                [0, 1, 5, 4],
                [2, 6, 7, 3],
                [0, 4, 6, 2],
                [1, 3, 7, 5],
            ] {
                t.push([base + f[0], base + f[1], base + f[2]]);
                t.push([base + f[0], base + f[2], base + f[3]]);
            }
        }
        (p, t)
    }

    fn mask_through(pose: &Pose, w: usize, h: usize) -> Vec<f32> {
        let (p, t) = figure();
        let search = CameraSearch::default();
        let view = pose.camera(&search, [w as u32, h as u32]).view().unwrap();
        let screen = view.project(&p).unwrap().screen;
        let raster = rasterize(&screen, &t).unwrap();
        raster
            .triangle
            .iter()
            .map(|&k| f32::from(u8::from(k != NO_TRIANGLE)))
            .collect()
    }

    #[test]
    fn recovers_a_camera_from_one_silhouette() {
        let (p, t) = figure();
        let truth = Pose {
            azimuth: 37.0,
            elevation: 18.0,
            distance: 6.0,
            target: [0.1, 0.05, 0.7],
        };
        let (w, h) = (320, 240);
        let mask = mask_through(&truth, w, h);
        let est = estimate_camera(&p, &t, &mask, w, h, &CameraSearch::default()).unwrap();
        assert!(est.iou > 0.97, "{est:?}");
        assert!(azimuth_gap(est.azimuth_deg, 37.0) < 5.0, "{est:?}");
        assert!((est.elevation_deg - 18.0).abs() < 5.0, "{est:?}");
        // Target and distance trade off along the view ray: compare eyes.
        let [_, _, z] = truth.axes();
        let eye_true = [0, 1, 2].map(|i| truth.target[i] + truth.distance * z[i]);
        let m = est.camera.world_from_camera;
        let gap = (0..3)
            .map(|i| (m[i][3] - eye_true[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(gap < 0.6, "eye {gap} from the truth: {est:?}");
        assert!(!est.ambiguous, "{est:?}");
        // The returned camera is valid and renders what was scored.
        let view = est.camera.view().unwrap();
        let raster = rasterize(&view.project(&p).unwrap().screen, &t).unwrap();
        let s: Vec<bool> = raster.triangle.iter().map(|&k| k != NO_TRIANGLE).collect();
        let m: Vec<bool> = mask.iter().map(|&v| v > 0.5).collect();
        assert!((iou(&s, &m) - est.iou).abs() < 1e-12);
    }

    #[test]
    fn a_mirror_symmetric_mesh_is_reported_ambiguous() {
        // One box seen from the front casts the silhouette it casts from
        // the back.
        let (p, t) = {
            let (p, t) = figure();
            (p[..8].to_vec(), t[..12].to_vec())
        };
        let truth = Pose {
            azimuth: 0.0,
            elevation: 10.0,
            distance: 5.0,
            target: [0.0, 0.0, 0.6],
        };
        let view = truth
            .camera(&CameraSearch::default(), [160, 160])
            .view()
            .unwrap();
        let raster = rasterize(&view.project(&p).unwrap().screen, &t).unwrap();
        let mask: Vec<f32> = raster
            .triangle
            .iter()
            .map(|&k| f32::from(u8::from(k != NO_TRIANGLE)))
            .collect();
        let est = estimate_camera(&p, &t, &mask, 160, 160, &CameraSearch::default()).unwrap();
        assert!(est.iou > 0.95 && est.ambiguous, "{est:?}");
    }

    #[test]
    fn deterministic_across_thread_counts() {
        let (p, t) = figure();
        let truth = Pose {
            azimuth: 200.0,
            elevation: 5.0,
            distance: 7.0,
            target: [0.0, 0.0, 0.6],
        };
        let mask = mask_through(&truth, 128, 128);
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| estimate_camera(&p, &t, &mask, 128, 128, &CameraSearch::default()))
                .unwrap()
        };
        assert_eq!(run(1), run(2));
    }

    #[test]
    fn bad_input_is_refused_before_any_render() {
        let (p, t) = figure();
        let search = CameraSearch::default();
        let mask = vec![1.0; 64 * 64];
        let msg = |r: Result<CameraEstimate>| match r {
            Err(Error::Input(m)) => m,
            other => panic!("expected an input error, got {other:?}"),
        };
        assert!(msg(estimate_camera(&p, &[], &mask, 64, 64, &search)).contains("no faces"));
        assert!(msg(estimate_camera(
            &p,
            &t,
            &vec![0.0; 64 * 64],
            64,
            64,
            &search
        ))
        .contains("empty"));
        assert!(msg(estimate_camera(&p, &t, &mask, 64, 63, &search)).contains("64x63"));
        assert!(
            msg(estimate_camera(&p, &[[0, 1, 999]], &mask, 64, 64, &search)).contains("beyond")
        );
        let mut nan = p.clone();
        nan[3][1] = f64::NAN;
        assert!(msg(estimate_camera(&nan, &t, &mask, 64, 64, &search)).contains("NaN"));
        let flat = vec![[1.0, 2.0, 3.0]; 8];
        assert!(
            msg(estimate_camera(&flat, &t[..12], &mask, 64, 64, &search)).contains("no extent")
        );
        let no_grid = CameraSearch {
            elevations_deg: vec![85.0],
            ..Default::default()
        };
        assert!(msg(estimate_camera(&p, &t, &mask, 64, 64, &no_grid)).contains("elevations"));
    }
}
