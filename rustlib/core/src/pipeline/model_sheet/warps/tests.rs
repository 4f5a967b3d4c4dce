use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::mesh::shapes::{concat, cube, uv_sphere};
use crate::mesh::TriMesh;
use crate::render::NO_TRIANGLE;
use limber_testkit::gradient::{max_relative_error, numeric_gradient};

/// A box of half-extents `half` around `center` (a scaled unit cube).
fn block(center: Vec3, half: Vec3) -> TriMesh {
    let mut m = cube(Vec3::ZERO, 1.0, false);
    for p in m.positions.iter_mut() {
        *p = center + *p * half;
    }
    m
}

/// A blocky character: torso, head, two arms, two legs and a belt around
/// the torso (a label boundary painted on the surface, seen from every
/// side). Returns positions, triangles, the label of each triangle and
/// per-vertex colours (each part has its own vertices, so colours are flat
/// per part).
struct Character {
    positions: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
    triangle_label: Vec<u32>,
    vertex_colours: Vec<[f32; 3]>,
    palette: Vec<[f32; 3]>,
}

fn character() -> Character {
    let palette = vec![
        [0.85, 0.2, 0.2],
        [0.95, 0.8, 0.6],
        [0.2, 0.6, 0.25],
        [0.2, 0.3, 0.8],
        [0.95, 0.85, 0.1],
    ];
    let parts: Vec<(TriMesh, u32)> = vec![
        (
            block(Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.3, 0.2, 0.35)),
            0,
        ),
        (uv_sphere(Vec3::new(0.0, 0.0, 1.6), 0.22, 16, 10), 1),
        (
            block(Vec3::new(0.45, 0.0, 1.05), Vec3::new(0.1, 0.1, 0.3)),
            2,
        ),
        (
            block(Vec3::new(-0.45, 0.0, 1.05), Vec3::new(0.1, 0.1, 0.3)),
            2,
        ),
        (
            block(Vec3::new(0.15, 0.0, 0.35), Vec3::new(0.11, 0.11, 0.33)),
            3,
        ),
        (
            block(Vec3::new(-0.15, 0.0, 0.35), Vec3::new(0.11, 0.11, 0.33)),
            3,
        ),
        (
            block(Vec3::new(0.0, 0.0, 0.92), Vec3::new(0.31, 0.21, 0.07)),
            4,
        ),
    ];
    let meshes: Vec<TriMesh> = parts.iter().map(|(m, _)| m.clone()).collect();
    let all = concat(&meshes);
    let mut triangle_label = Vec::new();
    let mut vertex_colours = Vec::new();
    for (m, l) in &parts {
        triangle_label.extend(std::iter::repeat_n(*l, m.triangles.len()));
        vertex_colours.extend(std::iter::repeat_n(palette[*l as usize], m.positions.len()));
    }
    Character {
        positions: all.positions.iter().map(|p| p.to_array()).collect(),
        triangles: all.triangles,
        triangle_label,
        vertex_colours,
        palette,
    }
}

fn camera(yaw: f64, res: u32) -> Camera {
    Camera::model_sheet(yaw, [0.0, 0.0, 0.95], 5.0, 2.2, [res, res])
}

/// The label of every pixel of the render of `ch` by `cam`.
fn render_labels(ch: &Character, cam: &Camera) -> Vec<u32> {
    let res = cam.resolution[0] as usize;
    let v = WorkingView {
        view: cam.view().unwrap(),
        size: WorkingSize::new(res, res, res),
    };
    let r = v.rasterize(&ch.positions, &ch.triangles).unwrap();
    r.triangle
        .iter()
        .map(|&t| {
            if t == NO_TRIANGLE {
                BACKGROUND
            } else {
                ch.triangle_label[t as usize]
            }
        })
        .collect()
}

fn random_grid(seed: u64, n: usize, res: usize, amplitude: f32) -> BsplineGrid<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let c = (0..n * n)
        .map(|_| {
            [
                amplitude * (2.0 * rng.random::<f32>() - 1.0),
                amplitude * (2.0 * rng.random::<f32>() - 1.0),
            ]
        })
        .collect();
    BsplineGrid::new(n, res, res, c).unwrap()
}

/// Nearest-pixel lookup, BACKGROUND outside.
fn label_at(labels: &[u32], res: usize, q: [f32; 2]) -> u32 {
    if !(q[0] >= 0.0 && q[1] >= 0.0) || q[0] as usize >= res || q[1] as usize >= res {
        return BACKGROUND;
    }
    labels[q[0] as usize + res * q[1] as usize]
}

/// A drawing whose content is the render displaced by `truth`: the mesh
/// point rendered at `p` is drawn at `p + D(p)`, i.e. drawing(q) =
/// render(unwarp(q)). Returns (labels, I_col, mask).
fn distorted_drawing(
    ch: &Character,
    render: &[u32],
    res: usize,
    truth: &BsplineGrid<f32>,
) -> (Vec<u32>, Image, Mask) {
    let mut labels = Vec::with_capacity(res * res);
    for y in 0..res {
        for x in 0..res {
            let p = unwarp_point(truth, [x as f32 + 0.5, y as f32 + 0.5]);
            labels.push(label_at(render, res, p));
        }
    }
    let colour = Image::new(
        res,
        res,
        labels
            .iter()
            .map(|&l| {
                if l == BACKGROUND {
                    [1.0, 1.0, 1.0, 0.0]
                } else {
                    let c = ch.palette[l as usize];
                    [c[0], c[1], c[2], 1.0]
                }
            })
            .collect(),
    )
    .unwrap();
    let mask = Mask::from_bools(
        res,
        res,
        &labels.iter().map(|&l| l != BACKGROUND).collect::<Vec<_>>(),
    )
    .unwrap();
    (labels, colour, mask)
}

/// A sheet of `yaws` views at `res` px, each drawing distorted by its own
/// random smooth warp of `amplitude` px (n = 6).
struct Sheet {
    ch: Character,
    cameras: Vec<Camera>,
    yaws: Vec<f64>,
    renders: Vec<Vec<u32>>,
    truths: Vec<BsplineGrid<f32>>,
    labels: Vec<Vec<u32>>,
    colours: Vec<Image>,
    masks: Vec<Mask>,
}

fn sheet(yaws: &[f64], res: usize, amplitude: f32) -> Sheet {
    let ch = character();
    let cameras: Vec<Camera> = yaws.iter().map(|&y| camera(y, res as u32)).collect();
    let renders: Vec<Vec<u32>> = cameras.iter().map(|c| render_labels(&ch, c)).collect();
    let truths: Vec<BsplineGrid<f32>> = (0..yaws.len())
        .map(|k| random_grid(100 + k as u64, 6, res, amplitude))
        .collect();
    let (mut labels, mut colours, mut masks) = (Vec::new(), Vec::new(), Vec::new());
    for (r, t) in renders.iter().zip(&truths) {
        let (l, c, m) = distorted_drawing(&ch, r, res, t);
        labels.push(l);
        colours.push(c);
        masks.push(m);
    }
    Sheet {
        ch,
        cameras,
        yaws: yaws.to_vec(),
        renders,
        truths,
        labels,
        colours,
        masks,
    }
}

fn fit(s: &Sheet, cfg: &WarpConfig) -> (Vec<BsplineGrid<f32>>, WarpLog) {
    fit_warps(
        &s.ch.positions,
        &s.ch.triangles,
        Some(&s.ch.vertex_colours),
        &s.cameras,
        &s.yaws,
        &s.masks,
        &s.colours,
        &s.labels,
        s.ch.palette.len(),
        cfg,
        &Job::new(),
    )
    .unwrap()
}

/// Label mismatch over the render's mask pixels between the render and the
/// drawing pulled back by `grids` (Eq. 7 with nearest sampling).
fn mismatch(s: &Sheet, grids: &[BsplineGrid<f32>], res: usize) -> f64 {
    let (mut bad, mut total) = (0usize, 0usize);
    for (k, g) in grids.iter().enumerate() {
        for y in 0..res {
            for x in 0..res {
                let want = s.renders[k][x + res * y];
                if want == BACKGROUND {
                    continue;
                }
                total += 1;
                let q = warp_point(g, [x as f32 + 0.5, y as f32 + 0.5]);
                bad += (label_at(&s.labels[k], res, q) != want) as usize;
            }
        }
    }
    bad as f64 / total as f64
}

/// Mean |D_fit - D_true| over the render's mask pixels, in pixels.
fn displacement_error(s: &Sheet, grids: &[BsplineGrid<f32>]) -> f64 {
    let (mut sum, mut count) = (0f64, 0usize);
    for (k, g) in grids.iter().enumerate() {
        let a = g.displacement();
        let b = s.truths[k].displacement();
        for (i, (da, db)) in a.iter().zip(&b).enumerate() {
            if s.renders[k][i] != BACKGROUND {
                sum += (((da[0] - db[0]) as f64).powi(2) + ((da[1] - db[1]) as f64).powi(2)).sqrt();
                count += 1;
            }
        }
    }
    sum / count as f64
}

#[test]
fn point_displacement_matches_the_grid_and_unwarp_inverts_warp() {
    let g = random_grid(1, 7, 40, 3.0);
    let d = g.displacement();
    for y in 0..40 {
        for x in 0..40 {
            let q = warp_point(&g, [x as f32 + 0.5, y as f32 + 0.5]);
            let want = d[x + 40 * y];
            assert!((q[0] - x as f32 - 0.5 - want[0]).abs() < 1e-5);
            assert!((q[1] - y as f32 - 0.5 - want[1]).abs() < 1e-5);
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for _ in 0..200 {
        let p = [rng.random::<f32>() * 40.0, rng.random::<f32>() * 40.0];
        let back = unwarp_point(&g, warp_point(&g, p));
        assert!(
            (back[0] - p[0]).abs() < 1e-3 && (back[1] - p[1]).abs() < 1e-3,
            "{p:?} -> {back:?}"
        );
    }
    // Beyond the border the field is held constant.
    let edge = warp_point(&g, [40.0, 20.0]);
    let out = warp_point(&g, [47.0, 20.0]);
    assert!((out[0] - edge[0] - 7.0).abs() < 1e-5 && (out[1] - edge[1]).abs() < 1e-5);
}

#[test]
fn view_pairs_follow_yaw_order_and_close_the_loop_below_180() {
    assert_eq!(problem::view_pairs(&[0.0]), vec![]);
    assert_eq!(problem::view_pairs(&[0.0, 90.0]), vec![(0, 1)]);
    assert_eq!(
        problem::view_pairs(&[180.0, 0.0, 90.0]),
        vec![(1, 2), (0, 2)]
    );
    assert_eq!(
        problem::view_pairs(&[270.0, 0.0, 90.0, 180.0]),
        vec![(1, 2), (2, 3), (0, 3), (0, 1)]
    );
    assert_eq!(problem::view_pairs(&[-90.0, 0.0]), vec![(0, 1)]);
    assert_eq!(problem::view_pairs(&[0.0, 180.0]), vec![]);
}

#[test]
fn gradient_check_of_the_full_objective() {
    // Tiny case, f64: two views of the character at 32 px, distorted
    // drawings, every term of Eq. 13 switched on, random warps, a blurred
    // image level (the coarse-to-fine operands) and a regulariser lattice
    // coarser than the image (its derivative rescaling).
    let s = sheet(&[0.0, 90.0], 32, 1.5);
    let cfg = WarpConfig {
        grid_size: 5,
        lambda_cons: 0.7,
        lambda_reg: 0.05,
        mask_weight: 0.6,
        tau: 3.0,
        surface_points: 300,
        ..WarpConfig::default()
    };
    let inputs = Inputs {
        positions: &s.ch.positions,
        triangles: &s.ch.triangles,
        vertex_colours: Some(&s.ch.vertex_colours),
        cameras: &s.cameras,
        yaws: &s.yaws,
        masks: &s.masks,
        colours: &s.colours,
        labels: &s.labels,
        label_count: s.ch.palette.len(),
    };
    let mut prep = prepare::<f64>(&inputs, &cfg).unwrap();
    prep.objective.reg_lattice = 12;
    assert!(
        prep.objective.pairs.len() > 10,
        "{} terms",
        prep.objective.pairs.len()
    );
    prep.objective.images = prep
        .images
        .iter()
        .map(|im| {
            ImagePair::new(
                problem::blur(&im.source, 0.8).unwrap(),
                problem::blur(&im.target, 0.8).unwrap(),
            )
            .unwrap()
        })
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let grids: Vec<BsplineGrid<f64>> = (0..2)
        .map(|_| {
            BsplineGrid::new(
                5,
                32,
                32,
                (0..25)
                    .map(|_| {
                        [
                            2.0 * rng.random::<f64>() - 1.0,
                            2.0 * rng.random::<f64>() - 1.0,
                        ]
                    })
                    .collect(),
            )
            .unwrap()
        })
        .collect();
    let (terms, grads) = prep.objective.evaluate(&grids, true).unwrap();
    assert!(
        terms.image > 0.0 && terms.consistency > 0.0 && terms.regulariser > 0.0,
        "{terms:?}"
    );
    let x0: Vec<f64> = grids
        .iter()
        .flat_map(|g| g.control.iter().flatten().copied())
        .collect();
    let analytic: Vec<f64> = grads
        .iter()
        .flat_map(|g| g.iter().flatten().copied())
        .collect();
    let objective = &prep.objective;
    let numeric = numeric_gradient(
        &mut |x| {
            let gs: Vec<BsplineGrid<f64>> = x
                .chunks(50)
                .map(|c| {
                    BsplineGrid::new(5, 32, 32, c.chunks(2).map(|v| [v[0], v[1]]).collect())
                        .unwrap()
                })
                .collect();
            objective.evaluate(&gs, false).unwrap().0.total
        },
        &x0,
        1e-6,
    );
    let err = max_relative_error(&analytic, &numeric);
    assert!(err < 1e-5, "max relative error {err}");
}

#[test]
fn rejects_bad_inputs_with_named_culprits() {
    let s = sheet(&[0.0, 90.0], 32, 0.0);
    let cfg = WarpConfig::default();
    let job = Job::new();
    let run = |cams: &[Camera], labels: &[Vec<u32>], yaws: &[f64], cfg: &WarpConfig| {
        fit_warps(
            &s.ch.positions,
            &s.ch.triangles,
            Some(&s.ch.vertex_colours),
            cams,
            yaws,
            &s.masks,
            &s.colours,
            labels,
            s.ch.palette.len(),
            cfg,
            &job,
        )
        .unwrap_err()
        .to_string()
    };
    let e = run(&s.cameras[..1], &s.labels, &s.yaws, &cfg);
    assert!(e.contains("1 cameras but 2 yaws"), "{e}");
    let mut persp = s.cameras.clone();
    persp[1].kind = CameraKind::Perspective;
    assert!(run(&persp, &s.labels, &s.yaws, &cfg).contains("view 1"));
    let mut bad = s.labels.clone();
    bad[0][5] = 17;
    let e = run(&s.cameras, &bad, &s.yaws, &cfg);
    assert!(e.contains("label 17") && e.contains("(5, 0)"), "{e}");
    let e = run(
        &s.cameras,
        &s.labels,
        &s.yaws,
        &WarpConfig {
            grid_size: 3,
            ..cfg.clone()
        },
    );
    assert!(e.contains("grid_size"), "{e}");
    let mut small = s.cameras.clone();
    small[0].resolution = [16, 32];
    assert!(run(&small, &s.labels, &s.yaws, &cfg).contains("the camera renders 16x32"));
}

#[test]
fn deterministic_across_thread_counts_and_cancellable() {
    let s = sheet(&[0.0, 90.0, 180.0], 48, 2.0);
    let cfg = WarpConfig {
        steps: 12,
        surface_points: 500,
        ..WarpConfig::default()
    };
    let run = |t| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build()
            .unwrap()
            .install(|| fit(&s, &cfg).0)
    };
    assert_eq!(run(1), run(2));
    let job = Job::new();
    job.cancel();
    let e = fit_warps(
        &s.ch.positions,
        &s.ch.triangles,
        None,
        &s.cameras,
        &s.yaws,
        &s.masks,
        &s.colours,
        &s.labels,
        s.ch.palette.len(),
        &cfg,
        &job,
    );
    assert_eq!(e.unwrap_err(), Error::Cancelled);
}

#[test]
fn recovers_known_drawing_distortions() {
    // Known answer: each of four drawings is the render displaced by its own
    // smooth warp (up to 3 px); fitting against the undistorted mesh must
    // pull the drawings back onto the renders and recover the warps.
    let res = 128;
    let s = sheet(&[0.0, 90.0, 180.0, 270.0], res, 3.0);
    let zeros: Vec<BsplineGrid<f32>> = (0..4)
        .map(|_| BsplineGrid::zeros(6, res, res).unwrap())
        .collect();
    let before = mismatch(&s, &zeros, res);
    let err_before = displacement_error(&s, &zeros);
    let t = Instant::now();
    let (grids, log) = fit(&s, &WarpConfig::default());
    let secs = t.elapsed().as_secs_f64();
    let after = mismatch(&s, &grids, res);
    let err_after = displacement_error(&s, &grids);
    eprintln!(
        "known warps: label mismatch {before:.4} -> {after:.4}, |D - D_true| {err_before:.3} -> {err_after:.3} px, \
         agreement {:.4} -> {:.4}, loss {:?} -> {:?}, {secs:.2} s",
        log.label_agreement_before, log.label_agreement_after, log.initial, log.final_loss
    );
    assert!(after < 0.3 * before, "mismatch {before} -> {after}");
    assert!(
        err_after < 1.0,
        "displacement error {err_before} -> {err_after}"
    );
    assert!(log.final_loss.total < log.initial.total);
    assert!(log.label_agreement_after > log.label_agreement_before);
    assert!(
        log.max_jacobian_norm.iter().all(|&j| j < 1.0),
        "{:?}",
        log.max_jacobian_norm
    );
}

#[test]
fn loss_ablation_of_fig_11() {
    // Fig. 11 as numbers: cross-view label agreement of surface points and
    // label mismatch against the render, for no warps, image loss only,
    // consistency loss only, and both.
    let res = 96;
    let s = sheet(&[0.0, 90.0, 180.0, 270.0], res, 2.5);
    let base = WarpConfig::default();
    let runs = [
        (
            "image only",
            WarpConfig {
                lambda_cons: 0.0,
                ..base.clone()
            },
        ),
        (
            "consistency only",
            WarpConfig {
                lambda_img: 0.0,
                ..base.clone()
            },
        ),
        ("both", base.clone()),
    ];
    // Every run is scored on the same point set (that of the full objective).
    let inputs = Inputs {
        positions: &s.ch.positions,
        triangles: &s.ch.triangles,
        vertex_colours: Some(&s.ch.vertex_colours),
        cameras: &s.cameras,
        yaws: &s.yaws,
        masks: &s.masks,
        colours: &s.colours,
        labels: &s.labels,
        label_count: s.ch.palette.len(),
    };
    let prep = prepare::<f32>(&inputs, &base).unwrap();
    // The sheet is below the working resolution, so the returned grids are
    // the working ones.
    assert_eq!(prep.sizes[0].width, res);
    let score = |grids: &[BsplineGrid<f32>]| {
        label_agreement(&prep.objective.pairs, &prep.labels, &prep.sizes, grids)
    };
    let zeros: Vec<BsplineGrid<f32>> = (0..4)
        .map(|_| BsplineGrid::zeros(base.grid_size, res, res).unwrap())
        .collect();
    let none = score(&zeros);
    // Diagnostic: how often the undistorted renders agree at the terms.
    let render_agree = prep
        .objective
        .pairs
        .iter()
        .filter(|t| {
            let la = label_at(&s.renders[t.a], res, [t.pa[0] as f32, t.pa[1] as f32]);
            la != BACKGROUND
                && la == label_at(&s.renders[t.b], res, [t.pb[0] as f32, t.pb[1] as f32])
        })
        .count() as f64
        / prep.objective.pairs.len() as f64;
    let per_pair: Vec<(usize, usize, usize)> = prep
        .pairs
        .iter()
        .map(|&(a, b)| {
            (
                a,
                b,
                prep.objective
                    .pairs
                    .iter()
                    .filter(|t| t.a == a && t.b == b)
                    .count(),
            )
        })
        .collect();
    eprintln!(
        "ablation renders agree at {render_agree:.4} of {} terms, per pair {per_pair:?}",
        prep.objective.pairs.len()
    );
    eprintln!(
        "ablation no warps: agreement {none:.4}, render mismatch {:.4}",
        mismatch(&s, &zeros, res)
    );
    let mut out = Vec::new();
    for (name, cfg) in &runs {
        let (grids, log) = fit(&s, cfg);
        let agreement = score(&grids);
        let mm = mismatch(&s, &grids, res);
        eprintln!("ablation {name}: agreement {none:.4} -> {agreement:.4}, render mismatch {mm:.4}, final {:?}", log.final_loss);
        out.push((agreement, mm));
    }
    // Every data term improves cross-view agreement over no warps; with the
    // image loss (alone or with consistency) the drawings also re-align with
    // the render, while consistency alone distorts them (Fig. 11).
    for (a, _) in &out {
        assert!(*a > none, "{out:?} vs {none}");
    }
    assert!(out[2].1 <= out[0].1 + 0.005, "{out:?}");
    assert!(out[2].0 >= out[0].0 - 0.005, "{out:?}");
    assert!(out[1].1 > out[2].1, "{out:?}");
}

#[test]
#[ignore = "timing: 8 views at 1024 px; run with --ignored"]
fn timing_eight_views_at_1024() {
    let res = 1024;
    let ch = character();
    let yaws: Vec<f64> = (0..8).map(|k| 45.0 * k as f64).collect();
    let cameras: Vec<Camera> = yaws.iter().map(|&y| camera(y, res as u32)).collect();
    let labels: Vec<Vec<u32>> = cameras.iter().map(|c| render_labels(&ch, c)).collect();
    let identity = BsplineGrid::zeros(6, res, res).unwrap();
    let (mut colours, mut masks) = (Vec::new(), Vec::new());
    for l in &labels {
        let (_, c, m) = distorted_drawing(&ch, l, res, &identity);
        colours.push(c);
        masks.push(m);
    }
    let t = Instant::now();
    let (_, log) = fit_warps(
        &ch.positions,
        &ch.triangles,
        Some(&ch.vertex_colours),
        &cameras,
        &yaws,
        &masks,
        &colours,
        &labels,
        ch.palette.len(),
        &WarpConfig::default(),
        &Job::new(),
    )
    .unwrap();
    eprintln!(
        "8 views at 1024 px: {:.2} s in all (setup {:.2} s, optimise {:.2} s), {} terms",
        t.elapsed().as_secs_f64(),
        log.setup_seconds,
        log.optimise_seconds,
        log.consistency_terms
    );
}
