//! The whole model-sheet pipeline on a synthetic sheet with known answers:
//! silhouette IoU after each stage (Fig. 12), palette, triangle labels and
//! decal positions against the truth, determinism, and the documented
//! bad-input errors of `run`.

use glam::Vec3;
use limber_core::job::Job;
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
