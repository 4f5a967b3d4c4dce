//! Quality metrics of the model-sheet pipeline against a known answer
//! (paper 003's evaluation, measured on `limber_testkit::synth::model_sheet`
//! sheets): per-view silhouette IoU after each stage (the geometric
//! alignment analysis of Fig. 12: base mesh, fitted cameras, deformation,
//! ray warps), triangle label accuracy on seen and on unseen triangles,
//! palette error in CIELAB delta E (CIE 1976), and decal position error.
//!
//! Every function is a plain, deterministic function of its inputs; bad
//! inputs (mismatched sizes, out-of-range indices, empty sets) are
//! [`Error::input`] naming what is wrong.

use glam::Vec3;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::image::{delta_e76, srgb_to_lab, warp_image, BsplineGrid, Mask, Raster};
use crate::mesh::{Bvh, KdTree, TriMesh};
use crate::pipeline::model_sheet::types::BACKGROUND;
use crate::render::{rasterize, Camera, NO_TRIANGLE};

/// Intersection over union of two masks of the same size,
/// `|A and B| / |A or B|`; two empty masks agree perfectly (1.0).
pub fn silhouette_iou(a: &Mask, b: &Mask) -> Result<f64> {
    if a.width != b.width || a.height != b.height || a.data.len() != b.data.len() {
        return Err(Error::input(format!(
            "silhouette IoU needs two masks of one size, got {}x{} and {}x{}",
            a.width, a.height, b.width, b.height
        )));
    }
    let (mut inter, mut union) = (0u64, 0u64);
    for (&x, &y) in a.data.iter().zip(&b.data) {
        let (x, y) = (x != 0, y != 0);
        inter += (x && y) as u64;
        union += (x || y) as u64;
    }
    Ok(if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    })
}

/// The silhouette of a mesh through `camera`: pixels whose centre a
/// triangle covers (point-sampled, the rasteriser's coverage rule).
pub fn rendered_silhouette(
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    camera: &Camera,
) -> Result<Mask> {
    let view = camera.view()?;
    let pts: Vec<[f32; 3]> = positions.iter().map(|p| p.to_array()).collect();
    let proj = view.project::<f32>(&pts)?;
    let raster = rasterize(&proj.screen, triangles)?;
    Mask::new(
        raster.width,
        raster.height,
        raster
            .triangle
            .iter()
            .map(|&t| (t != NO_TRIANGLE) as u8)
            .collect(),
    )
}

/// A drawing's mask seen through a warp, Eq. 7 `W(M)(p) = M(p + D(p))`
/// (bilinear, set where the sampled value exceeds 1/2): the mask the
/// pipeline's rendered silhouette should match after the ray-warp stage.
pub fn warp_mask(mask: &Mask, warp: &BsplineGrid<f32>) -> Result<Mask> {
    let raster = Raster::new(
        mask.width,
        mask.height,
        1,
        mask.data.iter().map(|&v| v as f32).collect(),
    )?;
    let (out, _) = warp_image(&raster, warp)?;
    Mask::new(
        mask.width,
        mask.height,
        out.data.iter().map(|&v| (v > 0.5) as u8).collect(),
    )
}

/// Which triangles are seen: front-most at the centre of at least one
/// pixel in at least one of `cameras` (the split of label accuracy into
/// seen and unseen triangles).
pub fn seen_faces(
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    cameras: &[Camera],
) -> Result<Vec<bool>> {
    let pts: Vec<[f32; 3]> = positions.iter().map(|p| p.to_array()).collect();
    let mut seen = vec![false; triangles.len()];
    for camera in cameras {
        let proj = camera.view()?.project::<f32>(&pts)?;
        let raster = rasterize(&proj.screen, triangles)?;
        for &t in &raster.triangle {
            if let Some(s) = seen.get_mut(t as usize) {
                *s = true;
            }
        }
    }
    Ok(seen)
}

/// The truth label of every face of a mesh: the label of the truth
/// triangle closest (BVH closest point) to the face's centroid. Used to
/// score a reconstruction whose mesh differs from the truth.
pub fn transfer_labels(
    mesh_positions: &[Vec3],
    triangles: &[[u32; 3]],
    truth: &TriMesh,
    truth_labels: &[u32],
) -> Result<Vec<u32>> {
    if truth_labels.len() != truth.triangle_count() {
        return Err(Error::input(format!(
            "the truth mesh has {} triangles but {} truth labels; give one label per triangle",
            truth.triangle_count(),
            truth_labels.len()
        )));
    }
    let n = mesh_positions.len() as u64;
    if let Some(t) = triangles
        .iter()
        .position(|t| t.iter().any(|&v| v as u64 >= n))
    {
        return Err(Error::input(format!(
            "triangle {t} refers to vertex {:?}, but the mesh has only {n} vertices",
            triangles[t]
        )));
    }
    let centroids: Vec<Vec3> = triangles
        .iter()
        .map(|t| {
            t.iter()
                .map(|&v| mesh_positions[v as usize])
                .fold(Vec3::ZERO, |a, p| a + p)
                / 3.0
        })
        .collect();
    let hits = Bvh::build(truth).closest_points(&centroids)?;
    Ok(hits
        .iter()
        .map(|h| truth_labels[h.triangle as usize])
        .collect())
}

/// How a predicted palette matches the true one (CIELAB, delta E 1976).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PaletteMatch {
    /// For each predicted colour, the index of the nearest true colour.
    pub pred_to_truth: Vec<u32>,
    /// For each true colour, the index of the nearest predicted colour.
    pub truth_to_pred: Vec<u32>,
    /// Mean delta E over both directions (every predicted colour to its
    /// nearest true one and every true colour to its nearest predicted
    /// one): a symmetric palette distance.
    pub mean_delta_e: f64,
    /// Largest of those distances.
    pub max_delta_e: f64,
    /// Mean delta E of the true colours to their nearest predicted colours
    /// (how well the true palette is recovered).
    pub truth_mean_delta_e: f64,
    /// True colours that are no predicted colour's nearest (merged or
    /// missed by the prediction).
    pub unmatched_truth: usize,
    /// Predicted colours that are no true colour's nearest (spurious).
    pub unmatched_pred: usize,
}

fn nearest_lab(c: [f32; 3], set: &[[f32; 3]]) -> (u32, f64) {
    set.iter()
        .enumerate()
        .map(|(i, &s)| (i as u32, delta_e76(c, s) as f64))
        .fold(
            (0, f64::INFINITY),
            |best, x| if x.1 < best.1 { x } else { best },
        )
}

/// Matches a predicted sRGB palette to the true one: each colour to its
/// nearest in the other set in CIELAB (ties to the lower index), with the
/// delta E statistics and unmatched counts of [`PaletteMatch`].
pub fn match_palette(pred: &[[f32; 3]], truth: &[[f32; 3]]) -> Result<PaletteMatch> {
    if pred.is_empty() || truth.is_empty() {
        return Err(Error::input(format!(
            "palette matching needs colours on both sides, got {} predicted and {} true",
            pred.len(),
            truth.len()
        )));
    }
    for (what, set) in [("predicted", pred), ("true", truth)] {
        if let Some(i) = set.iter().position(|c| c.iter().any(|v| !v.is_finite())) {
            return Err(Error::input(format!(
                "{what} palette colour {i} is not finite: {:?}",
                set[i]
            )));
        }
    }
    let pred_lab: Vec<[f32; 3]> = pred.iter().map(|&c| srgb_to_lab(c)).collect();
    let truth_lab: Vec<[f32; 3]> = truth.iter().map(|&c| srgb_to_lab(c)).collect();
    let p2t: Vec<(u32, f64)> = pred_lab
        .iter()
        .map(|&c| nearest_lab(c, &truth_lab))
        .collect();
    let t2p: Vec<(u32, f64)> = truth_lab
        .iter()
        .map(|&c| nearest_lab(c, &pred_lab))
        .collect();
    let all: Vec<f64> = p2t.iter().chain(&t2p).map(|x| x.1).collect();
    let mut truth_hit = vec![false; truth.len()];
    for &(t, _) in &p2t {
        truth_hit[t as usize] = true;
    }
    let mut pred_hit = vec![false; pred.len()];
    for &(p, _) in &t2p {
        pred_hit[p as usize] = true;
    }
    Ok(PaletteMatch {
        pred_to_truth: p2t.iter().map(|x| x.0).collect(),
        truth_to_pred: t2p.iter().map(|x| x.0).collect(),
        mean_delta_e: all.iter().sum::<f64>() / all.len() as f64,
        max_delta_e: all.iter().cloned().fold(0.0, f64::max),
        truth_mean_delta_e: t2p.iter().map(|x| x.1).sum::<f64>() / t2p.len() as f64,
        unmatched_truth: truth_hit.iter().filter(|&&h| !h).count(),
        unmatched_pred: pred_hit.iter().filter(|&&h| !h).count(),
    })
}

/// Label accuracy over a set of faces.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LabelAccuracy {
    /// Faces in the set.
    pub faces: usize,
    /// Faces whose mapped predicted label equals the truth.
    pub correct: usize,
    /// `correct / faces`; `None` for an empty set.
    pub accuracy: Option<f64>,
}

/// Fraction of the faces selected by `faces` whose predicted label, mapped
/// to a true label by `mapping` (e.g. [`PaletteMatch::pred_to_truth`]),
/// equals the truth label (e.g. from [`transfer_labels`]). A face left
/// uncoloured ([`BACKGROUND`]) counts as wrong. Run it once with the seen
/// faces and once with the unseen ones ([`seen_faces`]).
pub fn label_accuracy(
    pred_labels: &[u32],
    truth_labels_for_faces: &[u32],
    mapping: &[u32],
    faces: &[bool],
) -> Result<LabelAccuracy> {
    if pred_labels.len() != truth_labels_for_faces.len() || pred_labels.len() != faces.len() {
        return Err(Error::input(format!(
            "label accuracy needs one predicted label, truth label and selection flag per face, got {}, {} and {}",
            pred_labels.len(),
            truth_labels_for_faces.len(),
            faces.len()
        )));
    }
    if let Some(f) = pred_labels
        .iter()
        .position(|&l| l != BACKGROUND && l as usize >= mapping.len())
    {
        return Err(Error::input(format!(
            "face {f} has predicted label {} but the mapping covers only {} labels",
            pred_labels[f],
            mapping.len()
        )));
    }
    let (mut n, mut correct) = (0usize, 0usize);
    for ((&p, &t), &sel) in pred_labels.iter().zip(truth_labels_for_faces).zip(faces) {
        if !sel {
            continue;
        }
        n += 1;
        if p != BACKGROUND && mapping[p as usize] == t {
            correct += 1;
        }
    }
    Ok(LabelAccuracy {
        faces: n,
        correct,
        accuracy: (n > 0).then(|| correct as f64 / n as f64),
    })
}

/// Decal position error: symmetric nearest-neighbour distances between the
/// predicted and the true decal points (each predicted point to the nearest
/// true one and each true point to the nearest predicted one, kd-tree).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DecalError {
    /// Mean of all those distances, metres.
    pub mean: f64,
    /// Largest, metres.
    pub max: f64,
    /// `mean` over the character's bounding-box diagonal.
    pub mean_fraction: f64,
    /// `max` over the character's bounding-box diagonal.
    pub max_fraction: f64,
}

/// The bounding-box diagonal of a mesh (the scale of [`DecalError`]'s
/// fractions).
pub fn bounding_diagonal(mesh: &TriMesh) -> f64 {
    let (lo, hi) = mesh.bounds();
    (hi - lo).as_dvec3().length()
}

/// [`DecalError`] of `points` against `truth_points`; `diagonal` is the
/// character's bounding-box diagonal ([`bounding_diagonal`] of the truth).
pub fn decal_position_error(
    points: &[Vec3],
    truth_points: &[Vec3],
    diagonal: f64,
) -> Result<DecalError> {
    if !(diagonal.is_finite() && diagonal > 0.0) {
        return Err(Error::input(format!(
            "decal error needs a positive bounding-box diagonal, got {diagonal}"
        )));
    }
    if points.is_empty() || truth_points.is_empty() {
        return Err(Error::input(format!(
            "decal error needs points on both sides, got {} predicted and {} true; a decal that was not reconstructed has no position error to measure",
            points.len(),
            truth_points.len()
        )));
    }
    let pred_tree = KdTree::build(points)?;
    let truth_tree = KdTree::build(truth_points)?;
    let mut sum = 0f64;
    let mut max = 0f64;
    for (queries, tree) in [(points, &truth_tree), (truth_points, &pred_tree)] {
        for &q in queries {
            let d = (tree.nearest(q).1 as f64).sqrt();
            sum += d;
            max = max.max(d);
        }
    }
    let mean = sum / (points.len() + truth_points.len()) as f64;
    Ok(DecalError {
        mean,
        max,
        mean_fraction: mean / diagonal,
        max_fraction: max / diagonal,
    })
}

/// Per-view silhouette IoU of a mesh against the drawings' masks (the
/// Fig. 12 analysis): view `k` renders the mesh through `cameras[k]` and
/// compares it with `masks[k]`, seen through `warps[k]` (Eq. 7) when warps
/// are given. Call it after each stage: base mesh with the initial cameras,
/// with the fitted cameras, the deformed mesh, and with the ray warps.
pub fn view_ious(
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    cameras: &[Camera],
    masks: &[Mask],
    warps: Option<&[BsplineGrid<f32>]>,
) -> Result<Vec<f64>> {
    if cameras.len() != masks.len() || warps.is_some_and(|w| w.len() != masks.len()) {
        return Err(Error::input(format!(
            "view IoU needs one camera (and warp, if any) per mask, got {} cameras, {} masks, {} warps",
            cameras.len(),
            masks.len(),
            warps.map_or(0, |w| w.len())
        )));
    }
    (0..masks.len())
        .map(|k| {
            let rendered = rendered_silhouette(positions, triangles, &cameras[k])?;
            match warps {
                Some(w) => silhouette_iou(&rendered, &warp_mask(&masks[k], &w[k])?),
                None => silhouette_iou(&rendered, &masks[k]),
            }
        })
        .collect()
}

/// The appearance scores of one reconstruction against the truth.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AppearanceScore {
    pub palette: PaletteMatch,
    /// Label accuracy on the reconstruction's faces seen by its cameras.
    pub seen: LabelAccuracy,
    /// Label accuracy on the faces no camera sees (labels propagated).
    pub unseen: LabelAccuracy,
    /// One per true decal, `None` where the reconstruction has no points
    /// for it.
    pub decals: Vec<Option<DecalError>>,
}

/// Scores a reconstructed mesh's face labels, palette and decals against
/// the truth: palette by [`match_palette`], labels by [`transfer_labels`]
/// and [`label_accuracy`] split by [`seen_faces`] through `cameras` (the
/// reconstruction's own fitted cameras), decals by
/// [`decal_position_error`] (decal `i` of the reconstruction against true
/// decal `i`), scaled by the truth's [`bounding_diagonal`].
#[allow(clippy::too_many_arguments)]
pub fn score_appearance(
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    face_labels: &[u32],
    palette: &[[f32; 3]],
    decal_points: &[Vec<Vec3>],
    cameras: &[Camera],
    truth: &TriMesh,
    truth_face_labels: &[u32],
    truth_palette: &[[f32; 3]],
    truth_decal_points: &[Vec<Vec3>],
) -> Result<AppearanceScore> {
    if decal_points.len() != truth_decal_points.len() {
        return Err(Error::input(format!(
            "{} reconstructed decals for {} true decals; give one point set per decal (empty if missing)",
            decal_points.len(),
            truth_decal_points.len()
        )));
    }
    let palette_match = match_palette(palette, truth_palette)?;
    let truth_labels = transfer_labels(positions, triangles, truth, truth_face_labels)?;
    let seen = seen_faces(positions, triangles, cameras)?;
    let unseen: Vec<bool> = seen.iter().map(|s| !s).collect();
    let mapping = &palette_match.pred_to_truth;
    let seen_acc = label_accuracy(face_labels, &truth_labels, mapping, &seen)?;
    let unseen_acc = label_accuracy(face_labels, &truth_labels, mapping, &unseen)?;
    let diagonal = bounding_diagonal(truth);
    let decals = decal_points
        .iter()
        .zip(truth_decal_points)
        .map(|(p, t)| {
            if p.is_empty() {
                Ok(None)
            } else {
                decal_position_error(p, t, diagonal).map(Some)
            }
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(AppearanceScore {
        palette: palette_match,
        seen: seen_acc,
        unseen: unseen_acc,
        decals,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::shapes::{concat, cube};

    fn rect(w: usize, h: usize, x0: usize, y0: usize, x1: usize, y1: usize) -> Mask {
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                (x0 <= x && x < x1 && y0 <= y && y < y1) as u8
            })
            .collect();
        Mask::new(w, h, data).unwrap()
    }

    #[test]
    fn iou_of_known_rectangles() {
        // 10x10 at (0,0) and 10x10 at (5,0): intersection 50, union 150.
        let a = rect(20, 20, 0, 0, 10, 10);
        let b = rect(20, 20, 5, 0, 15, 10);
        assert!((silhouette_iou(&a, &b).unwrap() - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(silhouette_iou(&a, &a).unwrap(), 1.0);
        let c = rect(20, 20, 12, 12, 20, 20);
        assert_eq!(silhouette_iou(&a, &c).unwrap(), 0.0);
        assert!(silhouette_iou(&a, &rect(10, 20, 0, 0, 1, 1)).is_err());
    }

    #[test]
    fn zero_warp_keeps_a_mask_and_a_shift_moves_it() {
        let m = rect(32, 32, 8, 8, 20, 20);
        let zero = BsplineGrid::zeros(5, 32, 32).unwrap();
        assert_eq!(warp_mask(&m, &zero).unwrap(), m);
        // Equal control points shift by a constant: W(M)(p) = M(p + (3, 0)).
        let shift = BsplineGrid::new(5, 32, 32, vec![[3.0, 0.0]; 25]).unwrap();
        assert_eq!(warp_mask(&m, &shift).unwrap(), rect(32, 32, 5, 8, 17, 20));
    }

    #[test]
    fn permuted_palette_matches_with_zero_error_and_counts_misses() {
        let truth = [
            [0.9, 0.8, 0.7],
            [0.2, 0.4, 0.8],
            [0.8, 0.2, 0.2],
            [0.3, 0.3, 0.3],
        ];
        let pred = [truth[2], truth[0], truth[3], truth[1]];
        let m = match_palette(&pred, &truth).unwrap();
        assert_eq!(m.pred_to_truth, vec![2, 0, 3, 1]);
        assert_eq!(m.truth_to_pred, vec![1, 3, 0, 2]);
        assert!(m.mean_delta_e < 1e-4 && m.max_delta_e < 1e-4, "{m:?}");
        assert_eq!((m.unmatched_truth, m.unmatched_pred), (0, 0));
        // Missing one colour and adding a near-duplicate: one unmatched each
        // way, and the max error is the missing colour's distance.
        let pred = [truth[0], truth[1], truth[2], [0.21, 0.4, 0.8]];
        let m = match_palette(&pred, &truth).unwrap();
        assert_eq!((m.unmatched_truth, m.unmatched_pred), (1, 1), "{m:?}");
        let miss = (0..3)
            .map(|i| delta_e76(srgb_to_lab(truth[3]), srgb_to_lab(truth[i])) as f64)
            .fold(f64::INFINITY, f64::min);
        assert!(
            (m.max_delta_e - miss).abs() < 1e-4,
            "{} vs {miss}",
            m.max_delta_e
        );
        assert!(match_palette(&[], &truth).is_err());
    }

    #[test]
    fn label_accuracy_through_a_permutation() {
        let truth = [0, 1, 2, 2, 1, 0];
        // Predicted labels are a permutation of the truth's (pred l -> truth
        // mapping[l]), with face 5 wrong and face 4 uncoloured.
        let mapping = [2, 0, 1];
        let pred = [1, 2, 0, 0, BACKGROUND, 2];
        let all = label_accuracy(&pred, &truth, &mapping, &[true; 6]).unwrap();
        assert_eq!((all.faces, all.correct), (6, 4));
        assert!((all.accuracy.unwrap() - 4.0 / 6.0).abs() < 1e-12);
        let some = label_accuracy(
            &pred,
            &truth,
            &mapping,
            &[true, true, true, true, false, false],
        )
        .unwrap();
        assert_eq!(some.accuracy, Some(1.0));
        let none = label_accuracy(&pred, &truth, &mapping, &[false; 6]).unwrap();
        assert_eq!(none.accuracy, None);
        assert!(label_accuracy(&[7, 0, 0, 0, 0, 0], &truth, &mapping, &[true; 6]).is_err());
        assert!(label_accuracy(&pred[..3], &truth, &mapping, &[true; 6]).is_err());
    }

    #[test]
    fn transferred_labels_follow_the_nearest_truth_face() {
        // Two cubes with labels 4 and 9; a slightly shrunk copy gets the same.
        let a = cube(Vec3::new(-2.0, 0.0, 0.0), 0.5, false);
        let b = cube(Vec3::new(2.0, 0.0, 0.0), 0.5, false);
        let truth = concat(&[a, b]);
        let labels: Vec<u32> = (0..24).map(|t| if t < 12 { 4 } else { 9 }).collect();
        let shrunk: Vec<Vec3> = truth
            .positions
            .iter()
            .map(|p| {
                Vec3::new(p.x.signum() * 2.0, 0.0, 0.0)
                    + (*p - Vec3::new(p.x.signum() * 2.0, 0.0, 0.0)) * 0.8
            })
            .collect();
        let got = transfer_labels(&shrunk, &truth.triangles, &truth, &labels).unwrap();
        assert_eq!(got, labels);
        assert!(transfer_labels(&shrunk, &[[0, 1, 99]], &truth, &labels).is_err());
        assert!(transfer_labels(&shrunk, &truth.triangles, &truth, &labels[..5]).is_err());
    }

    #[test]
    fn decal_error_of_shifted_points() {
        let truth: Vec<Vec3> = (0..50)
            .map(|i| Vec3::new(i as f32 * 0.1, 0.0, 0.0))
            .collect();
        // A shift across the line: every nearest distance is exactly 0.03.
        let shifted: Vec<Vec3> = truth
            .iter()
            .map(|p| *p + Vec3::new(0.0, 0.03, 0.0))
            .collect();
        let e = decal_position_error(&shifted, &truth, 2.0).unwrap();
        assert!(
            (e.mean - 0.03).abs() < 1e-6 && (e.max - 0.03).abs() < 1e-6,
            "{e:?}"
        );
        assert!((e.mean_fraction - 0.015).abs() < 1e-6);
        // One outlier 1 m away dominates the max and adds to the mean both ways.
        let mut extra = truth.clone();
        extra.push(Vec3::new(2.5, 1.0, 0.0));
        let e = decal_position_error(&extra, &truth, 2.0).unwrap();
        assert!((e.max - 1.0).abs() < 1e-5, "{e:?}");
        assert!((e.mean - 1.0 / 101.0).abs() < 1e-6, "{e:?}");
        assert!(decal_position_error(&[], &truth, 2.0).is_err());
        assert!(decal_position_error(&truth, &truth, 0.0).is_err());
    }
}
