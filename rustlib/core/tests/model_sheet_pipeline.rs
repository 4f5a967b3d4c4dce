//! The whole model-sheet pipeline on a synthetic sheet with known answers:
//! silhouette IoU after each stage (Fig. 12), palette, triangle labels and
//! decal positions against the truth, determinism, and the documented
//! bad-input errors of `run`.

use glam::Vec3;
use limber_core::job::Job;
use limber_core::mesh::TriMesh;
use limber_core::pipeline::model_sheet::{self as sheet, metrics, Config, Input};
use limber_core::provider::dark_strokes::DarkStrokes;
use limber_core::Error;
use limber_testkit::synth::model_sheet::{synthetic_sheet, SheetSpec, SyntheticSheet};

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn sheet_input(s: &SyntheticSheet) -> Input {
    Input {
        mesh: s.base.clone(),
        vertex_colours: Some(s.base_colours.clone()),
        views: s.views.clone(),
        decals: s.decal_masks.clone(),
    }
}

fn small_sheet() -> SyntheticSheet {
    synthetic_sheet(&SheetSpec::at_resolution(4, 160, 1)).unwrap()
}

#[test]
fn synthetic_sheet_is_reconstructed_stage_by_stage() {
    let s = small_sheet();
    let input = sheet_input(&s);
    let (out, report) = sheet::run(
        &input,
        &Config::default(),
        &DarkStrokes::default(),
        &Job::new(),
    )
    .unwrap();
    let iou = &report.iou;
    let (base, cams, deformed, warped) = (
        mean(&iou.base),
        mean(&iou.cameras),
        mean(&iou.deformation),
        mean(&iou.ray_warps),
    );
    eprintln!(
        "IoU base {base:.3} cameras {cams:.3} deformation {deformed:.3} ray warps {warped:.3}"
    );
    // Each stage reduces the misalignment (Fig. 12), and the end result
    // matches the drawings closely.
    assert!(cams >= base - 1e-3, "cameras {cams} < base {base}");
    assert!(
        deformed > cams + 0.02,
        "deformation {deformed} vs cameras {cams}"
    );
    assert!(
        warped > deformed,
        "ray warps {warped} vs deformation {deformed}"
    );
    assert!(warped > 0.95, "final IoU {warped}");

    // Outputs follow the input mesh.
    assert_eq!(out.positions.len(), s.base.vertex_count());
    assert_eq!(out.face_labels.len(), s.base.triangle_count());
    assert!(out
        .face_labels
        .iter()
        .all(|&l| (l as usize) < out.palette.len()));

    // Palette: the five true colours, found exactly.
    let palette = metrics::match_palette(&out.palette, &s.truth_palette).unwrap();
    assert_eq!(out.palette.len(), s.truth_palette.len());
    assert!(
        palette.max_delta_e < 3.0,
        "palette delta E {}",
        palette.max_delta_e
    );

    // Triangle labels against the truth, on seen and unseen triangles.
    let positions: Vec<Vec3> = out.positions.iter().map(|&p| Vec3::from(p)).collect();
    let truth = metrics::transfer_labels(
        &positions,
        &s.base.triangles,
        &s.truth,
        &s.truth_face_labels,
    )
    .unwrap();
    let seen = metrics::seen_faces(&positions, &s.base.triangles, &out.cameras).unwrap();
    let acc =
        metrics::label_accuracy(&out.face_labels, &truth, &palette.pred_to_truth, &seen).unwrap();
    let unseen: Vec<bool> = seen.iter().map(|&b| !b).collect();
    let acc_unseen =
        metrics::label_accuracy(&out.face_labels, &truth, &palette.pred_to_truth, &unseen).unwrap();
    eprintln!(
        "label accuracy seen {:?} unseen {:?}",
        acc.accuracy, acc_unseen.accuracy
    );
    assert!(
        acc.accuracy.unwrap() > 0.82,
        "seen accuracy {:?}",
        acc.accuracy
    );
    if let Some(a) = acc_unseen.accuracy {
        assert!(a > 0.5, "unseen accuracy {a}");
    }

    // Decals land near their true 3D places.
    let truth_points: Vec<Vec3> = s
        .true_decals
        .iter()
        .flat_map(|d| d.points.iter().map(|&p| Vec3::from(p)))
        .collect();
    let points: Vec<Vec3> = out.decals.points.iter().map(|&p| Vec3::from(p)).collect();
    assert!(!points.is_empty());
    let err =
        metrics::decal_position_error(&points, &truth_points, metrics::bounding_diagonal(&s.truth))
            .unwrap();
    eprintln!(
        "decal error mean {:.4} max {:.4} of the diagonal",
        err.mean_fraction, err.max_fraction
    );
    assert!(
        err.mean_fraction < 0.04,
        "decal error {}",
        err.mean_fraction
    );
    assert!(!out.boundary_edges.is_empty());
    assert_eq!(out.cameras.len(), 4);
}

#[test]
fn same_input_and_seed_give_the_same_output() {
    let s = synthetic_sheet(&SheetSpec::at_resolution(3, 96, 2)).unwrap();
    let input = sheet_input(&s);
    let mut config = Config::default();
    config.deform.iterations = 20;
    config.warps.steps = 30;
    let (a, _) = sheet::run(&input, &config, &DarkStrokes::default(), &Job::new()).unwrap();
    let (b, _) = sheet::run(&input, &config, &DarkStrokes::default(), &Job::new()).unwrap();
    assert_eq!(a.positions, b.positions);
    assert_eq!(a.face_labels, b.face_labels);
    assert_eq!(a.decals.points, b.decals.points);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let (c, _) =
        pool.install(|| sheet::run(&input, &config, &DarkStrokes::default(), &Job::new()).unwrap());
    assert_eq!(a.positions, c.positions, "one thread vs the default pool");
    assert_eq!(a.face_labels, c.face_labels);
}

#[test]
fn bad_input_is_refused_before_work() {
    let s = synthetic_sheet(&SheetSpec::at_resolution(3, 64, 0)).unwrap();
    let good = sheet_input(&s);
    let run = |input: &Input| {
        sheet::run(
            input,
            &Config::default(),
            &DarkStrokes::default(),
            &Job::new(),
        )
    };
    let is_input = |r: Result<(sheet::Output, sheet::Report), Error>, what: &str| match r {
        Err(Error::Input(m)) => m,
        other => panic!(
            "{what}: expected an input error, got {:?}",
            other.map(|_| ())
        ),
    };
    let mut repeated = good.clone();
    repeated.views[1].yaw_deg = repeated.views[0].yaw_deg;
    eprintln!("{}", is_input(run(&repeated), "repeated yaw"));
    let mut no_views = good.clone();
    no_views.views.clear();
    eprintln!("{}", is_input(run(&no_views), "no views"));
    let mut colours = good.clone();
    colours.vertex_colours = Some(vec![[0.5; 3]; 3]);
    eprintln!("{}", is_input(run(&colours), "vertex colour count"));
    let mut empty = good.clone();
    empty.views[2].mask.data.iter_mut().for_each(|v| *v = 0);
    eprintln!("{}", is_input(run(&empty), "empty mask"));
    let mut sizes = good.clone();
    let small = synthetic_sheet(&SheetSpec::at_resolution(3, 48, 0)).unwrap();
    sizes.views[1] = small.views[1].clone();
    eprintln!("{}", is_input(run(&sizes), "views of different sizes"));
    let mut decal = good.clone();
    if let Some(d) = decal.decals.first_mut() {
        d.view = 7;
    }
    eprintln!("{}", is_input(run(&decal), "decal of an unknown view"));
    let job = Job::new();
    job.cancel();
    assert!(matches!(
        sheet::run(&good, &Config::default(), &DarkStrokes::default(), &job),
        Err(Error::Cancelled)
    ));
}

/// The metrics themselves (paper 003's evaluation): the true mesh seen by
/// the true cameras scores perfectly, the base mesh does not.
#[test]
fn the_truth_scores_itself_perfectly_and_the_base_does_not() {
    let s = synthetic_sheet(&SheetSpec {
        supersample: 1,
        warp_amplitude_px: 0.0,
        ..SheetSpec::at_resolution(3, 96, 4)
    })
    .unwrap();
    let masks: Vec<limber_core::image::Mask> = s.views.iter().map(|v| v.mask.clone()).collect();
    let truth_ious = metrics::view_ious(
        &s.truth.positions,
        &s.truth.triangles,
        &s.true_cameras,
        &masks,
        None,
    )
    .unwrap();
    let base_ious = metrics::view_ious(
        &s.base.positions,
        &s.base.triangles,
        &s.true_cameras,
        &masks,
        None,
    )
    .unwrap();
    eprintln!("truth IoUs {truth_ious:?}, base IoUs {base_ious:?}");
    for (t, b) in truth_ious.iter().zip(&base_ious) {
        assert!(*t > 0.97, "truth IoU {t}");
        assert!(*b < *t - 0.03, "base IoU {b} vs truth {t}");
    }
    let decals: Vec<Vec<Vec3>> = s
        .true_decals
        .iter()
        .map(|d| d.points.iter().map(|p| Vec3::from_array(*p)).collect())
        .collect();
    let score = metrics::score_appearance(
        &s.truth.positions,
        &s.truth.triangles,
        &s.truth_face_labels,
        &s.truth_palette,
        &decals,
        &s.true_cameras,
        &s.truth,
        &s.truth_face_labels,
        &s.truth_palette,
        &decals,
    )
    .unwrap();
    assert!(score.palette.max_delta_e < 1e-4);
    assert_eq!(score.seen.accuracy, Some(1.0));
    eprintln!("seen {:?} unseen {:?}", score.seen, score.unseen);
    assert!(score.unseen.faces > 0, "3 views leave faces unseen");
    assert_eq!(score.unseen.accuracy, Some(1.0));
    assert!(score.decals.iter().all(|d| d.as_ref().unwrap().max < 1e-6));
}

/// `mesh` renumbered in order of first use by its triangles, and its
/// flat-shaded export (every triangle with its own three vertices, as
/// Blender's glTF exporter writes hard edges) with, per exported vertex,
/// the renumbered vertex it copies.
fn renumbered_and_flat_shaded(mesh: &TriMesh) -> (TriMesh, TriMesh, Vec<u32>) {
    let mut new_index = vec![u32::MAX; mesh.vertex_count()];
    let mut positions = Vec::new();
    let triangles: Vec<[u32; 3]> = mesh
        .triangles
        .iter()
        .map(|tri| {
            tri.map(|v| {
                if new_index[v as usize] == u32::MAX {
                    new_index[v as usize] = positions.len() as u32;
                    positions.push(mesh.positions[v as usize]);
                }
                new_index[v as usize]
            })
        })
        .collect();
    let renumbered = TriMesh::new(positions, triangles).unwrap();
    let source: Vec<u32> = renumbered.triangles.iter().flatten().copied().collect();
    let flat = TriMesh::new(
        source
            .iter()
            .map(|&v| renumbered.positions[v as usize])
            .collect(),
        (0..renumbered.triangle_count() as u32)
            .map(|t| [3 * t, 3 * t + 1, 3 * t + 2])
            .collect(),
    )
    .unwrap();
    (renumbered, flat, source)
}

/// Issue 17 item 7: a base split at hard edges is welded for the stages and
/// split again on output: the output keeps the split vertices, copies of
/// one point stay together, and the result is the unsplit base's.
#[test]
fn a_base_split_at_hard_edges_gives_the_welded_result_without_tears() {
    let s = synthetic_sheet(&SheetSpec::at_resolution(3, 96, 2)).unwrap();
    let (whole, flat, source) = renumbered_and_flat_shaded(&s.base);
    let colours_of = |mesh: &TriMesh| -> Vec<[f32; 3]> {
        mesh.positions
            .iter()
            .map(|p| [0.5 + 0.3 * p.x, 0.5 + 0.2 * p.z, 0.5 - 0.3 * p.y])
            .collect()
    };
    let input_of = |mesh: &TriMesh| Input {
        mesh: mesh.clone(),
        vertex_colours: Some(colours_of(mesh)),
        views: s.views.clone(),
        decals: s.decal_masks.clone(),
    };
    let mut config = Config::default();
    config.deform.iterations = 20;
    config.warps.steps = 30;
    let lines = DarkStrokes::default();
    let (split_out, split_report) =
        sheet::run(&input_of(&flat), &config, &lines, &Job::new()).unwrap();
    let (whole_out, whole_report) =
        sheet::run(&input_of(&whole), &config, &lines, &Job::new()).unwrap();
    // The output follows the split input, vertex for vertex.
    assert_eq!(split_out.positions.len(), flat.vertex_count());
    assert_eq!(split_out.face_labels.len(), flat.triangle_count());
    // No tears: the copies of a point stay together ...
    let diagonal = metrics::bounding_diagonal(&s.base) as f32;
    let mut first: Vec<Option<Vec3>> = vec![None; whole.vertex_count()];
    let mut copies_gap = vec![0.0f32; whole.vertex_count()];
    for (p, &v) in split_out.positions.iter().zip(&source) {
        let p = Vec3::from(*p);
        match first[v as usize] {
            None => first[v as usize] = Some(p),
            Some(q) => copies_gap[v as usize] = copies_gap[v as usize].max((p - q).length()),
        }
    }
    let apart = copies_gap.iter().filter(|&&g| g > 1e-6 * diagonal).count();
    let widest = copies_gap.iter().copied().fold(0.0f32, f32::max);
    eprintln!(
        "{apart} of {} points come apart, by up to {:.3} % of the diagonal",
        whole.vertex_count(),
        100.0 * widest / diagonal
    );
    assert_eq!(widest, 0.0);
    assert_eq!(split_report.weld.input_vertices, flat.vertex_count());
    assert_eq!(split_report.weld.welded_vertices, whole.vertex_count());
    assert_eq!(whole_report.weld.vertices_merged, 0);
    // ... where the unsplit result has it.
    let mut gap = 0.0f32;
    for (p, &v) in split_out.positions.iter().zip(&source) {
        gap = gap.max((Vec3::from(*p) - Vec3::from(whole_out.positions[v as usize])).length());
    }
    let moved = whole_out
        .positions
        .iter()
        .zip(&whole.positions)
        .map(|(a, b)| (Vec3::from(*a) - *b).length())
        .fold(0.0f32, f32::max);
    eprintln!(
        "{} exported vertices welded to {}; largest gap between copies {gap:e} ({} of the diagonal); largest move {:.3} of the diagonal",
        flat.vertex_count(),
        whole.vertex_count(),
        gap / diagonal,
        moved / diagonal
    );
    assert_eq!(gap, 0.0);
    assert!(moved > 1e-3 * diagonal);
    // Labels, colours and decals are the unsplit base's.
    assert_eq!(split_out.face_labels, whole_out.face_labels);
    assert_eq!(split_out.decals.points, whole_out.decals.points);
    assert_eq!(split_out.decals.nearest_face, whole_out.decals.nearest_face);
    // Boundary edges: every unsplit one comes back as its split copies.
    let back: std::collections::BTreeSet<[u32; 2]> = split_out
        .boundary_edges
        .iter()
        .map(|e| {
            let [a, b] = e.map(|v| source[v as usize]);
            [a.min(b), a.max(b)]
        })
        .collect();
    let expected: std::collections::BTreeSet<[u32; 2]> =
        whole_out.boundary_edges.iter().copied().collect();
    assert!(!expected.is_empty());
    assert_eq!(back, expected);
}
