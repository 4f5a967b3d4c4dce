//! Convergence tests of the differentiable renderer on problems with known
//! answers: fit a cube to a 16x16 silhouette, recover a rigid transform from
//! one colour image, recover a skinned character's pose from silhouettes in
//! three views. Gradients flow only through the renderer's hand-written
//! backward passes (antialias for silhouettes, barycentrics for shading).
//!
//! The optimiser is a plain Adam written here, and skinning is rigid-part
//! skinning through a chain of revolute joints, so the tests depend only on
//! the renderer and the image losses.

use limber_core::loss::image::l2;
use limber_core::render::antialias::{
    antialias, antialias_backward, antialias_events, EdgeTopology,
};
use limber_core::render::camera::{Camera, CameraKind, CameraView, SensorFit};
use limber_core::render::interp::{interpolate, interpolate_backward};
use limber_core::render::raster::{rasterize, rasterize_backward};
use limber_core::render::soft::{soft_silhouette, soft_silhouette_backward};

type V3 = [f64; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn normalize(a: V3) -> V3 {
    let l = dot(a, a).sqrt();
    [a[0] / l, a[1] / l, a[2] / l]
}

/// 3x3 rotation by `angle` about unit `axis` (Rodrigues), rows first.
fn rotation(axis: V3, angle: f64) -> [[f64; 3]; 3] {
    let (s, c) = angle.sin_cos();
    let [x, y, z] = axis;
    let t = 1.0 - c;
    [
        [c + x * x * t, x * y * t - z * s, x * z * t + y * s],
        [y * x * t + z * s, c + y * y * t, y * z * t - x * s],
        [z * x * t - y * s, z * y * t + x * s, c + z * z * t],
    ]
}
fn mat_vec(m: &[[f64; 3]; 3], v: V3) -> V3 {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}
fn mat_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut m = [[0.0; 3]; 3];
    for r in 0..3 {
        for c in 0..3 {
            m[r][c] = (0..3).map(|k| a[r][k] * b[k][c]).sum();
        }
    }
    m
}

/// A perspective camera at `eye` looking at `target`, +Z roughly up.
fn look_at(eye: V3, target: V3, res: u32) -> CameraView {
    let z = normalize(sub(eye, target));
    let x = normalize(cross([0.0, 0.0, 1.0], z));
    let y = cross(z, x);
    let mut m = [[0.0; 4]; 4];
    for r in 0..3 {
        m[r] = [x[r], y[r], z[r], eye[r]];
    }
    m[3][3] = 1.0;
    Camera {
        kind: CameraKind::Perspective,
        lens_mm: 50.0,
        sensor_width_mm: 36.0,
        sensor_height_mm: 24.0,
        sensor_fit: SensorFit::Auto,
        ortho_scale: None,
        resolution: [res, res],
        world_from_camera: m,
        clip_start: 0.1,
        fps: None,
    }
    .view()
    .unwrap()
}

/// A closed box mesh (8 vertices, 12 outward-wound triangles) appended to
/// `positions` / `triangles`.
fn push_box(positions: &mut Vec<V3>, triangles: &mut Vec<[u32; 3]>, lo: V3, hi: V3) {
    let base = positions.len() as u32;
    for i in 0..8 {
        positions.push([
            if i & 1 == 0 { lo[0] } else { hi[0] },
            if i & 2 == 0 { lo[1] } else { hi[1] },
            if i & 4 == 0 { lo[2] } else { hi[2] },
        ]);
    }
    let quads = [
        [0, 2, 3, 1],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 6, 7, 3],
        [0, 4, 6, 2],
        [1, 3, 7, 5],
    ];
    for q in quads {
        triangles.push([base + q[0], base + q[1], base + q[2]]);
        triangles.push([base + q[0], base + q[2], base + q[3]]);
    }
}

/// A box subdivided `n` times per side, with each vertex's colour a smooth
/// function of its position (so shading constrains the pose).
fn coloured_box(n: usize, half: f64) -> (Vec<V3>, Vec<[u32; 3]>, Vec<f64>) {
    let mut positions: Vec<V3> = Vec::new();
    let mut triangles = Vec::new();
    // Six faces, each an (n+1)^2 grid with its own vertices.
    let faces: [(usize, f64); 6] = [
        (0, 1.0),
        (0, -1.0),
        (1, 1.0),
        (1, -1.0),
        (2, 1.0),
        (2, -1.0),
    ];
    for (axis, sign) in faces {
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        let base = positions.len() as u32;
        for j in 0..=n {
            for i in 0..=n {
                let mut p = [0.0; 3];
                p[axis] = sign * half;
                p[u] = -half + 2.0 * half * i as f64 / n as f64;
                p[v] = -half + 2.0 * half * j as f64 / n as f64;
                positions.push(p);
            }
        }
        let idx = |i: usize, j: usize| base + (j * (n + 1) + i) as u32;
        for j in 0..n {
            for i in 0..n {
                let (a, b, c, d) = (idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1));
                if sign > 0.0 {
                    triangles.push([a, b, c]);
                    triangles.push([a, c, d]);
                } else {
                    triangles.push([a, c, b]);
                    triangles.push([a, d, c]);
                }
            }
        }
    }
    let colours = positions
        .iter()
        .flat_map(|p| {
            let q = p.map(|c| c / half);
            [
                0.5 + 0.4 * q[0],
                0.5 + 0.4 * q[1] * q[2],
                0.5 + 0.3 * q[2] + 0.1 * q[0] * q[1],
            ]
        })
        .collect();
    (positions, triangles, colours)
}

/// Adam (Kingma and Ba) with the usual defaults, for these tests only.
struct Adam {
    lr: f64,
    m: Vec<f64>,
    v: Vec<f64>,
    t: i32,
}
impl Adam {
    fn new(n: usize, lr: f64) -> Self {
        Self {
            lr,
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        }
    }
    fn step(&mut self, x: &mut [f64], g: &[f64]) {
        self.t += 1;
        let (b1, b2) = (0.9f64, 0.999f64);
        for i in 0..x.len() {
            self.m[i] = b1 * self.m[i] + (1.0 - b1) * g[i];
            self.v[i] = b2 * self.v[i] + (1.0 - b2) * g[i] * g[i];
            let mh = self.m[i] / (1.0 - b1.powi(self.t));
            let vh = self.v[i] / (1.0 - b2.powi(self.t));
            x[i] -= self.lr * mh / (vh.sqrt() + 1e-8);
        }
    }
}

/// Antialiased silhouette of a mesh and, given the image gradient, the
/// gradient with respect to world positions.
struct SilhouetteRender {
    image: Vec<f64>,
    coverage: Vec<f64>,
}

fn silhouette(
    view: &CameraView,
    p: &[V3],
    tris: &[[u32; 3]],
    topo: &EdgeTopology,
    d_image: Option<&[f64]>,
) -> (SilhouetteRender, Vec<V3>) {
    let proj = view.project(p).unwrap();
    let r = rasterize(&proj.screen, tris).unwrap();
    let ev = antialias_events(&r, &proj.screen, tris, topo).unwrap();
    let coverage = r.coverage();
    let image = antialias(&coverage, 1, &ev).unwrap();
    let grad = match d_image {
        Some(g) => {
            let (_, d_screen) =
                antialias_backward(&coverage, 1, &ev, &proj.screen, tris, g).unwrap();
            view.project_backward(&proj, &d_screen).unwrap()
        }
        None => Vec::new(),
    };
    (SilhouetteRender { image, coverage }, grad)
}

fn iou(a: &[f64], b: &[f64]) -> f64 {
    let inter: f64 = a.iter().zip(b).map(|(x, y)| x.min(*y)).sum();
    let union: f64 = a.iter().zip(b).map(|(x, y)| x.max(*y)).sum();
    inter / union
}

#[test]
fn fits_cube_vertices_to_a_16x16_silhouette() {
    let view = look_at([3.0, -4.0, 2.5], [0.0, 0.0, 0.0], 16);
    let (mut target_p, mut tris) = (Vec::new(), Vec::new());
    push_box(
        &mut target_p,
        &mut tris,
        [-0.55, -0.45, -0.5],
        [0.5, 0.6, 0.55],
    );
    let topo = EdgeTopology::new(&tris, 8).unwrap();
    let target = silhouette(&view, &target_p, &tris, &topo, None).0;
    // Start smaller and off-centre: about half the target's pixels.
    let mut x: Vec<f64> = target_p
        .iter()
        .flat_map(|p| [0.6 * p[0] + 0.15, 0.6 * p[1] - 0.1, 0.6 * p[2] + 0.1])
        .collect();
    let to_points = |x: &[f64]| x.chunks(3).map(|c| [c[0], c[1], c[2]]).collect::<Vec<V3>>();
    let start = silhouette(&view, &to_points(&x), &tris, &topo, None).0;
    let (start_loss, _) = l2(&start.image, &target.image, 1, None).unwrap();
    assert!(iou(&start.coverage, &target.coverage) < 0.6);
    let mut adam = Adam::new(x.len(), 0.01);
    for _ in 0..300 {
        let cur = silhouette(&view, &to_points(&x), &tris, &topo, None).0;
        let (_, g_img) = l2(&cur.image, &target.image, 1, None).unwrap();
        let (_, g) = silhouette(&view, &to_points(&x), &tris, &topo, Some(&g_img));
        let flat: Vec<f64> = g.into_iter().flatten().collect();
        adam.step(&mut x, &flat);
    }
    let end = silhouette(&view, &to_points(&x), &tris, &topo, None).0;
    let (end_loss, _) = l2(&end.image, &target.image, 1, None).unwrap();
    let end_iou = iou(&end.coverage, &target.coverage);
    assert!(
        end_loss < 0.05 * start_loss,
        "loss {start_loss} -> {end_loss}"
    );
    assert!(end_iou > 0.95, "IoU {end_iou}");
}

/// Rigid pose: translation `x[0..3]`, then rotations `x[3]` about X,
/// `x[4]` about Y, `x[5]` about Z (applied X first) around `centre`.
fn rigid(x: &[f64], centre: V3, rest: &[V3]) -> (Vec<V3>, [V3; 3]) {
    let rz = rotation([0.0, 0.0, 1.0], x[5]);
    let ry = rotation([0.0, 1.0, 0.0], x[4]);
    let rx = rotation([1.0, 0.0, 0.0], x[3]);
    let m = mat_mul(&rz, &mat_mul(&ry, &rx));
    let t = [x[0], x[1], x[2]];
    let posed = rest
        .iter()
        .map(|&p| add(add(centre, t), mat_vec(&m, sub(p, centre))))
        .collect();
    // World axes of the three revolute joints (Z outermost).
    let axes = [
        mat_vec(&mat_mul(&rz, &ry), [1.0, 0.0, 0.0]),
        mat_vec(&rz, [0.0, 1.0, 0.0]),
        [0.0, 0.0, 1.0],
    ];
    (posed, axes)
}

fn colour_render(
    view: &CameraView,
    p: &[V3],
    tris: &[[u32; 3]],
    topo: &EdgeTopology,
    colours: &[f64],
    d_image: Option<&[f64]>,
) -> (Vec<f64>, Vec<V3>) {
    let proj = view.project(p).unwrap();
    let r = rasterize(&proj.screen, tris).unwrap();
    let shaded = interpolate(&r, tris, colours, 3).unwrap();
    let ev = antialias_events(&r, &proj.screen, tris, topo).unwrap();
    let image = antialias(&shaded, 3, &ev).unwrap();
    let Some(g) = d_image else {
        return (image, Vec::new());
    };
    let (d_shaded, mut d_screen) =
        antialias_backward(&shaded, 3, &ev, &proj.screen, tris, g).unwrap();
    let (_, d_bary) = interpolate_backward(&r, tris, colours, 3, &d_shaded).unwrap();
    let d_from_bary = rasterize_backward(&r, &proj.screen, tris, &d_bary).unwrap();
    for (a, b) in d_screen.iter_mut().zip(&d_from_bary) {
        for c in 0..3 {
            a[c] += b[c];
        }
    }
    (image, view.project_backward(&proj, &d_screen).unwrap())
}

#[test]
fn recovers_a_rigid_transform_from_one_colour_image() {
    let view = look_at([1.6, -2.6, 1.4], [0.0, 0.0, 0.0], 64);
    let (rest, tris, colours) = coloured_box(4, 0.4);
    let topo = EdgeTopology::new(&tris, rest.len()).unwrap();
    let centre = [0.0; 3];
    let truth = [0.08, -0.06, 0.05, 0.12, -0.1, 0.15];
    let target = colour_render(
        &view,
        &rigid(&truth, centre, &rest).0,
        &tris,
        &topo,
        &colours,
        None,
    )
    .0;
    let mut x = vec![0.0; 6];
    let mut adam = Adam::new(6, 0.004);
    for it in 0..400 {
        if it == 250 {
            adam.lr = 0.001;
        }
        let (posed, axes) = rigid(&x, centre, &rest);
        let img = colour_render(&view, &posed, &tris, &topo, &colours, None).0;
        let (_, g_img) = l2(&img, &target, 3, None).unwrap();
        let (_, g_p) = colour_render(&view, &posed, &tris, &topo, &colours, Some(&g_img));
        // d v / d t = I; d v / d angle_k = axis_k x (v - centre - t).
        let pivot = add(centre, [x[0], x[1], x[2]]);
        let mut g = [0.0; 6];
        for (v, gv) in posed.iter().zip(&g_p) {
            for c in 0..3 {
                g[c] += gv[c];
            }
            for k in 0..3 {
                g[3 + k] += dot(cross(axes[k], sub(*v, pivot)), *gv);
            }
        }
        adam.step(&mut x, &g);
    }
    for k in 0..3 {
        assert!(
            (x[k] - truth[k]).abs() < 0.01,
            "translation {x:?} vs {truth:?}"
        );
        assert!(
            (x[3 + k] - truth[3 + k]).abs() < 0.02,
            "rotation {x:?} vs {truth:?}"
        );
    }
}

/// A revolute joint: rotates its subtree by `angle` about `axis` (given in
/// its parent's rest frame) through `pivot` (rest position).
struct Joint {
    parent: Option<usize>,
    pivot: V3,
    axis: V3,
}

/// Poses a rigid-part character: each vertex follows one joint (weight 1,
/// the innermost joint of its part). Returns posed vertices and per-joint
/// world axis and world pivot, for `d v / d angle_k = axis_k x (v - pivot_k)`.
fn pose(
    joints: &[Joint],
    angles: &[f64],
    rest: &[V3],
    part_joint: &[Option<usize>],
) -> (Vec<V3>, Vec<(V3, V3)>) {
    // world_from_rest of each joint: rotation and translation.
    let mut xf: Vec<([[f64; 3]; 3], V3)> = Vec::new();
    let mut frames = Vec::new();
    for (j, joint) in joints.iter().enumerate() {
        let (pr, pt) = joint.parent.map_or(
            (
                [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                [0.0; 3],
            ),
            |p| xf[p],
        );
        let world_axis = mat_vec(&pr, joint.axis);
        let world_pivot = add(mat_vec(&pr, joint.pivot), pt);
        frames.push((world_axis, world_pivot));
        // G_j = G_parent T(pivot) R T(-pivot).
        let r = rotation(joint.axis, angles[j]);
        let rot = mat_mul(&pr, &r);
        let local_t = sub(joint.pivot, mat_vec(&r, joint.pivot));
        xf.push((rot, add(mat_vec(&pr, local_t), pt)));
    }
    let posed = rest
        .iter()
        .zip(part_joint)
        .map(|(&p, j)| match j {
            Some(j) => add(mat_vec(&xf[*j].0, p), xf[*j].1),
            None => p,
        })
        .collect();
    (posed, frames)
}

#[test]
fn recovers_a_skinned_pose_from_three_silhouettes() {
    let (mut rest, mut tris) = (Vec::new(), Vec::new());
    let mut part: Vec<Option<usize>> = Vec::new();
    let mut add_part =
        |lo: V3, hi: V3, joint: Option<usize>, rest: &mut Vec<V3>, tris: &mut Vec<[u32; 3]>| {
            push_box(rest, tris, lo, hi);
            part.extend([joint; 8]);
        };
    add_part(
        [-0.2, -0.12, 0.7],
        [0.2, 0.12, 1.3],
        None,
        &mut rest,
        &mut tris,
    ); // torso
    add_part(
        [-0.1, -0.1, 1.32],
        [0.1, 0.1, 1.52],
        None,
        &mut rest,
        &mut tris,
    ); // head
    add_part(
        [0.2, -0.06, 1.18],
        [0.5, 0.06, 1.28],
        Some(1),
        &mut rest,
        &mut tris,
    ); // left upper arm
    add_part(
        [0.5, -0.05, 1.18],
        [0.8, 0.05, 1.27],
        Some(2),
        &mut rest,
        &mut tris,
    ); // left forearm
    add_part(
        [-0.5, -0.06, 1.18],
        [-0.2, 0.06, 1.28],
        Some(3),
        &mut rest,
        &mut tris,
    ); // right upper arm
    let joints = [
        Joint {
            parent: None,
            pivot: [0.2, 0.0, 1.23],
            axis: [0.0, 1.0, 0.0],
        }, // left shoulder, raise
        Joint {
            parent: Some(0),
            pivot: [0.2, 0.0, 1.23],
            axis: [0.0, 0.0, 1.0],
        }, // left shoulder, swing
        Joint {
            parent: Some(1),
            pivot: [0.5, 0.0, 1.23],
            axis: [0.0, 1.0, 0.0],
        }, // left elbow
        Joint {
            parent: None,
            pivot: [-0.2, 0.0, 1.23],
            axis: [0.0, 1.0, 0.0],
        }, // right shoulder
    ];
    let topo = EdgeTopology::new(&tris, rest.len()).unwrap();
    let views: Vec<CameraView> = [0.0, 90.0, 45.0]
        .iter()
        .map(|&yaw| {
            Camera::model_sheet(yaw, [0.0, 0.0, 1.1], 4.0, 2.0, [48, 48])
                .view()
                .unwrap()
        })
        .collect();
    let truth = [-0.45, 0.35, -0.5, 0.4];
    let target_p = pose(&joints, &truth, &rest, &part).0;
    let targets: Vec<Vec<f64>> = views
        .iter()
        .map(|v| silhouette(v, &target_p, &tris, &topo, None).0.image)
        .collect();
    // The target's forearm lies beyond the rest pose's silhouette, where the
    // antialias gradient (which lives on silhouette edges) cannot see it:
    // start with soft silhouettes (wide basin), finish with the exact pass.
    let sigma = 6.0;
    let soft_targets: Vec<Vec<f64>> = views
        .iter()
        .map(|v| {
            soft_silhouette(&v.project(&target_p).unwrap().screen, &tris, sigma)
                .unwrap()
                .image
        })
        .collect();
    let mut x = vec![0.0; 4];
    let mut adam = Adam::new(4, 0.02);
    for it in 0..400 {
        if it == 300 {
            adam.lr = 0.005;
        }
        let soft_stage = it < 150;
        let (posed, frames) = pose(&joints, &x, &rest, &part);
        let mut g_p = vec![[0.0; 3]; posed.len()];
        for (k, v) in views.iter().enumerate() {
            let g = if soft_stage {
                let proj = v.project(&posed).unwrap();
                let s = soft_silhouette(&proj.screen, &tris, sigma).unwrap();
                let (_, g_img) = l2(&s.image, &soft_targets[k], 1, None).unwrap();
                let d_screen = soft_silhouette_backward(&proj.screen, &tris, &s, &g_img).unwrap();
                v.project_backward(&proj, &d_screen).unwrap()
            } else {
                let img = silhouette(v, &posed, &tris, &topo, None).0.image;
                let (_, g_img) = l2(&img, &targets[k], 1, None).unwrap();
                silhouette(v, &posed, &tris, &topo, Some(&g_img)).1
            };
            for (a, b) in g_p.iter_mut().zip(&g) {
                for c in 0..3 {
                    a[c] += b[c];
                }
            }
        }
        // A vertex depends on its part's joint and every ancestor of it.
        let mut g = [0.0; 4];
        for (i, v) in posed.iter().enumerate() {
            let mut j = part[i];
            while let Some(k) = j {
                let (axis, pivot) = frames[k];
                g[k] += dot(cross(axis, sub(*v, pivot)), g_p[i]);
                j = joints[k].parent;
            }
        }
        adam.step(&mut x, &g);
    }
    for k in 0..4 {
        assert!(
            (x[k] - truth[k]).abs() < 0.05,
            "joint {k}: {x:?} vs {truth:?}"
        );
    }
    // The recovered pose also reproduces the silhouettes.
    let posed = pose(&joints, &x, &rest, &part).0;
    for (v, tgt) in views.iter().zip(&targets) {
        let img = silhouette(v, &posed, &tris, &topo, None).0.image;
        assert!(iou(&img, tgt) > 0.97);
    }
}
