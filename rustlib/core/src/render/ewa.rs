//! EWA projection of anisotropic 3D Gaussians to screen-space 2D Gaussians
//! (the image formation of 3D Gaussian Splatting, Kerbl et al. 2023, which
//! MorphGS renders with), with a hand-written backward.
//!
//! Gaussian `i` has a world centre `p`, log standard deviations
//! `log_scale = ln s` along its three local axes and a rotation quaternion
//! `q = (w, x, y, z)` (any non-zero length: it is normalised here, and the
//! gradient goes through the normalisation). Its world covariance is
//! 3DGS Eq. 6,
//!
//! ```text
//! Sigma = R S S^T R^T,   R = R(q / |q|),   S = diag(exp(log_scale)),
//! ```
//!
//! and its screen covariance is the EWA splatting approximation (Zwicker,
//! Pfister, van Baar, Gross 2001, "EWA Volume Splatting"; 3DGS Eq. 5): the
//! projection is linearised at the camera-space centre `t = W (p - eye)`,
//!
//! ```text
//! Sigma' = J W Sigma W^T J^T + 0.3 I   (pixels^2),
//! ```
//!
//! with `W` the camera-from-world rotation ([`CameraView::camera_from_world_rot`])
//! and `J` the 2x3 Jacobian of the screen position with respect to `t`:
//! for the perspective camera (`x = w/2 + f t_x / d`, `y = h/2 - f t_y / d`,
//! depth `d = -t_z`, Blender's camera looks down its -Z)
//!
//! ```text
//! J = [ f/d    0    f t_x/d^2 ]
//!     [ 0    -f/d  -f t_y/d^2 ]
//! ```
//!
//! and `J = [[k, 0, 0], [0, -k, 0]]` for the orthographic one, where the
//! projection is exactly affine and EWA is exact.
//!
//! Two details follow the reference 3DGS rasteriser (`computeCov2D` in
//! `diff-gaussian-rasterization`):
//! - The `+ 0.3 I` is its low-pass dilation: every splat is convolved with
//!   a screen-space Gaussian of variance 0.3 px^2, so that a Gaussian
//!   thinner than a pixel still covers at least about one pixel centre
//!   (without it, a needle-like Gaussian falls between pixel centres,
//!   flickers in and out of the image and gives no gradient); it also keeps
//!   `Sigma'` positive definite, so its inverse (the conic the splatter
//!   evaluates, [`super::splat::splat_covariance`]) always exists.
//! - Under perspective, `t_x / d` and `t_y / d` are clamped to 1.3 times the
//!   half field of view inside `J` only (the mean uses the true `t`): the
//!   linearisation of a Gaussian far outside the frustum would otherwise
//!   blow up its footprint. The clamped ratio has no gradient with respect
//!   to `t_x` (`t_y`); everything else is differentiated exactly.
//!
//! Gaussians at or behind the camera's `clip_start` are rejected, not culled:
//! a caller that wants culling removes them before projecting.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::real::Real;

use super::camera::CameraView;

/// Variance in pixels^2 of 3DGS's screen-space low-pass dilation (module doc).
pub const DILATION_PX2: f64 = 0.3;
/// Inside `J`, `t_x / d` and `t_y / d` are clamped to this many half fields
/// of view (3DGS `computeCov2D`).
pub const FRUSTUM_CLAMP: f64 = 1.3;
/// Projections of fewer Gaussians than this run on one thread.
const PARALLEL_MIN: usize = 256;

/// Anisotropic 3D Gaussians in world space, one entry per Gaussian in every
/// array.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldGaussians<T> {
    /// Centres `p_world`, metres.
    pub centre: Vec<[T; 3]>,
    /// `ln` of the standard deviations along the local axes, `ln(metres)`.
    pub log_scale: Vec<[T; 3]>,
    /// Rotation quaternions `(w, x, y, z)`, any non-zero length.
    pub rotation: Vec<[T; 4]>,
}

/// Screen-space Gaussians from [`project_ewa`].
#[derive(Debug, Clone, PartialEq)]
pub struct EwaProjection<T> {
    /// Screen means `(x_px, y_px)` (DESIGN.md conventions: x right, y down,
    /// pixel centres at `i + 0.5`).
    pub mean: Vec<[T; 2]>,
    /// View depth `d` in front of the camera, metres.
    pub depth: Vec<T>,
    /// Screen covariances `Sigma'` packed as `[xx, xy, yy]`, pixels^2.
    pub cov: Vec<[T; 3]>,
}

impl<T: Real> EwaProjection<T> {
    /// The projection of per-Gaussian `(mean, depth, cov)` entries.
    fn gather(entries: Vec<([T; 2], T, [T; 3])>) -> Self {
        let n = entries.len();
        let mut proj = EwaProjection {
            mean: Vec::with_capacity(n),
            depth: Vec::with_capacity(n),
            cov: Vec::with_capacity(n),
        };
        for (m, d, c) in entries {
            proj.mean.push(m);
            proj.depth.push(d);
            proj.cov.push(c);
        }
        proj
    }

    /// The projected Gaussians with their colours and opacities, ready for
    /// [`super::splat::splat_covariance`] (which validates the lengths).
    pub fn with_appearance(
        self,
        colour: Vec<[T; 3]>,
        opacity: Vec<T>,
    ) -> super::splat::CovarianceGaussians<T> {
        super::splat::CovarianceGaussians {
            mean: self.mean,
            depth: self.depth,
            cov: self.cov,
            colour,
            opacity,
        }
    }
}

/// Gradients of a scalar with respect to the world Gaussians' parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct EwaGradients<T> {
    pub centre: Vec<[T; 3]>,
    pub log_scale: Vec<[T; 3]>,
    /// With respect to the raw (unnormalised) quaternion.
    pub rotation: Vec<[T; 4]>,
}

type M3<T> = [[T; 3]; 3];
type M23<T> = [[T; 3]; 2];

/// Rotation matrix of the unit quaternion `(w, x, y, z)`.
fn rotation_of<T: Real>(n: [T; 4]) -> M3<T> {
    let [w, x, y, z] = n;
    let one = T::one();
    let two = T::of(2.0);
    [
        [
            one - two * (y * y + z * z),
            two * (x * y - w * z),
            two * (x * z + w * y),
        ],
        [
            two * (x * y + w * z),
            one - two * (x * x + z * z),
            two * (y * z - w * x),
        ],
        [
            two * (x * z - w * y),
            two * (y * z + w * x),
            one - two * (x * x + y * y),
        ],
    ]
}

/// Backward of [`rotation_of`]: `d n` from `d R`.
fn rotation_of_backward<T: Real>(n: [T; 4], d: &M3<T>) -> [T; 4] {
    let [w, x, y, z] = n;
    let two = T::of(2.0);
    let dw =
        two * (-z * d[0][1] + y * d[0][2] + z * d[1][0] - x * d[1][2] - y * d[2][0] + x * d[2][1]);
    let dx = two
        * (y * d[0][1] + z * d[0][2] + y * d[1][0] - two * x * d[1][1] - w * d[1][2]
            + z * d[2][0]
            + w * d[2][1]
            - two * x * d[2][2]);
    let dy = two
        * (-two * y * d[0][0] + x * d[0][1] + w * d[0][2] + x * d[1][0] + z * d[1][2]
            - w * d[2][0]
            + z * d[2][1]
            - two * y * d[2][2]);
    let dz = two
        * (-two * z * d[0][0] - w * d[0][1] + x * d[0][2] + w * d[1][0] - two * z * d[1][1]
            + y * d[1][2]
            + x * d[2][0]
            + y * d[2][1]);
    [dw, dx, dy, dz]
}

fn quat_norm<T: Real>(q: [T; 4]) -> T {
    (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt()
}

/// `L = R(q / |q|) diag(exp(log_scale))`, so that `Sigma = L L^T`, with the
/// pieces the backward needs: `(L, R, s, n, |q|)`.
fn factor<T: Real>(log_scale: [T; 3], q: [T; 4]) -> (M3<T>, M3<T>, [T; 3], [T; 4], T) {
    let len = quat_norm(q);
    let n = q.map(|v| v / len);
    let r = rotation_of(n);
    let s = log_scale.map(|v| v.exp());
    let l = [0, 1, 2].map(|i| [0, 1, 2].map(|j| r[i][j] * s[j]));
    (l, r, s, n, len)
}

/// World covariance `Sigma = R S S^T R^T` of one Gaussian (3DGS Eq. 6),
/// with `R` the rotation of `q / |q|` (`q = (w, x, y, z)`, non-zero) and
/// `S = diag(exp(log_scale))`.
pub fn covariance_3d<T: Real>(log_scale: [T; 3], rotation: [T; 4]) -> [[T; 3]; 3] {
    let (l, ..) = factor(log_scale, rotation);
    [0, 1, 2].map(|i| [0, 1, 2].map(|j| l[i][0] * l[j][0] + l[i][1] * l[j][1] + l[i][2] * l[j][2]))
}

/// The camera's constants in `T`.
struct Cam<T> {
    w: M3<T>,
    eye: [T; 3],
    k: T,
    half: [T; 2],
    /// Clamp of `t_x / d`, `t_y / d` inside `J` (perspective only).
    limit: [T; 2],
    perspective: bool,
}

impl<T: Real> Cam<T> {
    fn of(view: &CameraView) -> Self {
        let half = [view.width as f64 * 0.5, view.height as f64 * 0.5];
        Cam {
            w: view.camera_from_world_rot.map(|row| row.map(T::of)),
            eye: view.eye.map(T::of),
            k: T::of(view.px_per_unit),
            half: half.map(T::of),
            limit: half.map(|h| T::of(FRUSTUM_CLAMP * h / view.px_per_unit)),
            perspective: view.perspective,
        }
    }

    fn p_in_camera(&self, p: [T; 3]) -> [T; 3] {
        let d = [0, 1, 2].map(|c| p[c] - self.eye[c]);
        self.w
            .map(|row| row[0] * d[0] + row[1] * d[1] + row[2] * d[2])
    }

    /// `J` at camera-space `t` and the clamped ratios `(u, v)` with whether
    /// each is free (not clamped).
    fn jacobian(&self, t: [T; 3]) -> (M23<T>, [T; 2], [bool; 2]) {
        let k = self.k;
        let z = T::zero();
        if !self.perspective {
            return ([[k, z, z], [z, -k, z]], [z, z], [false, false]);
        }
        let d = -t[2];
        let mut ratio = [t[0] / d, t[1] / d];
        let mut free = [true, true];
        for a in 0..2 {
            if ratio[a] > self.limit[a] {
                ratio[a] = self.limit[a];
                free[a] = false;
            } else if ratio[a] < -self.limit[a] {
                ratio[a] = -self.limit[a];
                free[a] = false;
            }
        }
        let [u, v] = ratio;
        (
            [[k / d, z, k * u / d], [z, -k / d, -k * v / d]],
            ratio,
            free,
        )
    }
}

impl<T: Real> WorldGaussians<T> {
    fn validate(&self) -> Result<usize> {
        let n = self.centre.len();
        if self.log_scale.len() != n || self.rotation.len() != n {
            return Err(Error::input(format!(
                "3D Gaussian arrays disagree: {n} centres, {} log-scales, {} rotations; give one of each per Gaussian",
                self.log_scale.len(),
                self.rotation.len()
            )));
        }
        for i in 0..n {
            let finite = self.centre[i]
                .iter()
                .chain(&self.log_scale[i])
                .chain(&self.rotation[i])
                .all(|v| v.is_finite());
            if !finite {
                return Err(Error::input(format!(
                    "3D Gaussian {i} has a NaN or infinite centre, log-scale or rotation"
                )));
            }
            // exp(log_scale) must stay a finite, non-zero standard deviation
            // in f32 too.
            if let Some(v) = self.log_scale[i].iter().find(|v| v.to64().abs() > 30.0) {
                return Err(Error::input(format!(
                    "3D Gaussian {i} has log-scale {v:?}; log-scales must lie in [-30, 30] (standard deviations in metres, as ln)"
                )));
            }
            let len = quat_norm(self.rotation[i]).to64();
            if len.is_nan() || len < 1e-12 {
                return Err(Error::input(format!(
                    "3D Gaussian {i} has rotation quaternion {:?} of length {len:e}; give a non-zero quaternion (w, x, y, z)",
                    self.rotation[i]
                )));
            }
        }
        Ok(n)
    }
}

fn check_in_front<T: Real>(view: &CameraView, i: usize, t: [T; 3]) -> Result<()> {
    let depth = -t[2].to64();
    if depth > view.clip_start {
        Ok(())
    } else {
        Err(Error::input(format!(
            "3D Gaussian {i} is at depth {depth} m, not in front of the camera's clip_start {} m; remove (cull) Gaussians behind the camera before projecting",
            view.clip_start
        )))
    }
}

/// Mean, depth and covariance of one Gaussian (module doc).
fn project_one<T: Real>(
    cam: &Cam<T>,
    p: [T; 3],
    log_scale: [T; 3],
    q: [T; 4],
) -> ([T; 2], T, [T; 3]) {
    let (l, ..) = factor(log_scale, q);
    project_factored_one(cam, p, &l)
}

/// Mean, depth and covariance of a Gaussian given by its centre and a
/// covariance factor `L` (`Sigma = L L^T`).
fn project_factored_one<T: Real>(cam: &Cam<T>, p: [T; 3], l: &M3<T>) -> ([T; 2], T, [T; 3]) {
    let t = cam.p_in_camera(p);
    let d = -t[2];
    let mean = if cam.perspective {
        [
            cam.half[0] + cam.k * t[0] / d,
            cam.half[1] - cam.k * t[1] / d,
        ]
    } else {
        [cam.half[0] + cam.k * t[0], cam.half[1] - cam.k * t[1]]
    };
    let (j, ..) = cam.jacobian(t);
    let m = matmul_23_33(&j, &cam.w);
    let a = matmul_23_33(&m, l);
    let dil = T::of(DILATION_PX2);
    let cov = [
        dot3(a[0], a[0]) + dil,
        dot3(a[0], a[1]),
        dot3(a[1], a[1]) + dil,
    ];
    (mean, d, cov)
}

fn dot3<T: Real>(a: [T; 3], b: [T; 3]) -> T {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn matmul_23_33<T: Real>(a: &M23<T>, b: &M3<T>) -> M23<T> {
    a.map(|row| [0, 1, 2].map(|c| row[0] * b[0][c] + row[1] * b[1][c] + row[2] * b[2][c]))
}

/// Projects the Gaussians through `view` (module doc): screen means, depths
/// and covariances `Sigma' = J W Sigma W^T J^T + 0.3 I` (3DGS Eq. 5-6).
///
/// Errors, naming the Gaussian, on mismatched array lengths, a non-finite
/// value, a log-scale outside `[-30, 30]`, a zero quaternion, or a centre
/// at or behind the camera's `clip_start`. Deterministic (element-wise).
pub fn project_ewa<T: Real>(view: &CameraView, g: &WorldGaussians<T>) -> Result<EwaProjection<T>> {
    let n = g.validate()?;
    let cam = Cam::<T>::of(view);
    for i in 0..n {
        check_in_front(view, i, cam.p_in_camera(g.centre[i]))?;
    }
    let one = |i: usize| project_one(&cam, g.centre[i], g.log_scale[i], g.rotation[i]);
    let out = map_gaussians(n, one);
    Ok(EwaProjection::gather(out))
}

/// `one(i)` for every Gaussian in index order: sequential below
/// [`PARALLEL_MIN`], where threads cost more than they save; the result
/// is the same either way (each entry is computed alone).
fn map_gaussians<R: Send>(n: usize, one: impl Fn(usize) -> R + Sync + Send) -> Vec<R> {
    if n < PARALLEL_MIN {
        (0..n).map(one).collect()
    } else {
        (0..n)
            .into_par_iter()
            .with_min_len(PARALLEL_MIN)
            .map(one)
            .collect()
    }
}

/// Backward of one Gaussian's projection: `(d p, d log_scale, d q)` from
/// `d mean` and `d cov` (packed `[xx, xy, yy]`, `xy` counted once).
fn backward_one<T: Real>(
    cam: &Cam<T>,
    p: [T; 3],
    log_scale: [T; 3],
    q: [T; 4],
    d_mean: [T; 2],
    d_cov: [T; 3],
) -> ([T; 3], [T; 3], [T; 4]) {
    let (l, ..) = factor(log_scale, q);
    let (d_p, d_l) = backward_factored_one(cam, p, &l, d_mean, d_cov);
    let (d_log_scale, d_q) = covariance_factor_backward(log_scale, q, &d_l);
    (d_p, d_log_scale, d_q)
}

/// Backward of [`project_factored_one`]: `(d p, d L)`.
fn backward_factored_one<T: Real>(
    cam: &Cam<T>,
    p: [T; 3],
    l: &M3<T>,
    d_mean: [T; 2],
    d_cov: [T; 3],
) -> ([T; 3], M3<T>) {
    let zero = T::zero();
    let two = T::of(2.0);
    let half = T::of(0.5);
    let t = cam.p_in_camera(p);
    let (j, ratio, free) = cam.jacobian(t);
    let m = matmul_23_33(&j, &cam.w);
    let a = matmul_23_33(&m, l);
    // cov = A A^T + dil I: with the symmetric gradient G (off-diagonals
    // d_cov[1] / 2), dA = (G + G^T) A = 2 G A.
    let g = [[d_cov[0], half * d_cov[1]], [half * d_cov[1], d_cov[2]]];
    let d_a: M23<T> =
        [0, 1].map(|row| [0, 1, 2].map(|c| two * (g[row][0] * a[0][c] + g[row][1] * a[1][c])));
    // A = M L.
    let d_m: M23<T> = [0, 1].map(|row| [0, 1, 2].map(|c| dot3(d_a[row], l[c])));
    let d_l: M3<T> =
        [0, 1, 2].map(|row| [0, 1, 2].map(|c| m[0][row] * d_a[0][c] + m[1][row] * d_a[1][c]));
    // Camera-space gradient, through J (perspective) and the mean.
    let mut d_t = [zero; 3];
    let k = cam.k;
    if cam.perspective {
        // M = J W.
        let d_j: M23<T> = [0, 1].map(|row| [0, 1, 2].map(|c| dot3(d_m[row], cam.w[c])));
        let d = -t[2];
        let [u, v] = ratio;
        // J = [[k/d, 0, k u/d], [0, -k/d, -k v/d]]; gradient w.r.t. d.
        let mut d_d = -k / (d * d) * d_j[0][0] + k / (d * d) * d_j[1][1]
            - k * u / (d * d) * d_j[0][2]
            + k * v / (d * d) * d_j[1][2];
        let d_u = k / d * d_j[0][2];
        let d_v = -k / d * d_j[1][2];
        // u = t_x / d where not clamped.
        if free[0] {
            d_t[0] += d_u / d;
            d_d -= d_u * u / d;
        }
        if free[1] {
            d_t[1] += d_v / d;
            d_d -= d_v * v / d;
        }
        // mean = (w/2 + k t_x / d, h/2 - k t_y / d).
        d_t[0] += k / d * d_mean[0];
        d_d -= k * t[0] / (d * d) * d_mean[0];
        d_t[1] -= k / d * d_mean[1];
        d_d += k * t[1] / (d * d) * d_mean[1];
        d_t[2] = -d_d;
    } else {
        d_t[0] = k * d_mean[0];
        d_t[1] = -k * d_mean[1];
    }
    // t = W (p - eye).
    let d_p = [0, 1, 2].map(|c| cam.w[0][c] * d_t[0] + cam.w[1][c] * d_t[1] + cam.w[2][c] * d_t[2]);
    (d_p, d_l)
}

/// The covariance factor `L = R(q / |q|) diag(exp(log_scale))` of 3DGS
/// Eq. 6 (`Sigma = L L^T`), row-major. A Gaussian carried by a linear map
/// `A` (a skinning transform's linear part) has factor `A L`: that is how
/// deformed Gaussians reach [`project_ewa_factored`].
pub fn covariance_factor<T: Real>(log_scale: [T; 3], rotation: [T; 4]) -> [[T; 3]; 3] {
    factor(log_scale, rotation).0
}

/// Backward of [`covariance_factor`]: `(d log_scale, d q)` from `d L`, the
/// gradient going through the quaternion's normalisation.
pub fn covariance_factor_backward<T: Real>(
    log_scale: [T; 3],
    rotation: [T; 4],
    d_l: &[[T; 3]; 3],
) -> ([T; 3], [T; 4]) {
    let zero = T::zero();
    let (_, r, s, nq, len) = factor(log_scale, rotation);
    // L = R diag(s), s = exp(log_scale).
    let d_r: M3<T> = [0, 1, 2].map(|row| [0, 1, 2].map(|c| d_l[row][c] * s[c]));
    let d_log_scale =
        [0, 1, 2].map(|c| s[c] * (0..3).fold(zero, |acc, row| acc + d_l[row][c] * r[row][c]));
    // n = q / |q|: dq = (dn - n (n . dn)) / |q|.
    let d_n = rotation_of_backward(nq, &d_r);
    let nd = nq[0] * d_n[0] + nq[1] * d_n[1] + nq[2] * d_n[2] + nq[3] * d_n[3];
    let d_q = [0, 1, 2, 3].map(|c| (d_n[c] - nq[c] * nd) / len);
    (d_log_scale, d_q)
}

/// Gaussians given by centres and covariance factors `L` (`Sigma = L L^T`,
/// any real 3x3 matrix, row-major), e.g. canonical Gaussians carried by
/// linear blend skinning (`L = A L_canonical`).
#[derive(Debug, Clone, PartialEq)]
pub struct FactoredGaussians<T> {
    pub centre: Vec<[T; 3]>,
    pub factor: Vec<[[T; 3]; 3]>,
}

/// Gradients of [`project_ewa_factored_backward`].
#[derive(Debug, Clone, PartialEq)]
pub struct FactoredGradients<T> {
    pub centre: Vec<[T; 3]>,
    pub factor: Vec<[[T; 3]; 3]>,
}

fn validate_factored<T: Real>(view: &CameraView, g: &FactoredGaussians<T>) -> Result<usize> {
    let n = g.centre.len();
    if g.factor.len() != n {
        return Err(Error::input(format!(
            "factored Gaussians disagree: {n} centres but {} covariance factors",
            g.factor.len()
        )));
    }
    if let Some(i) = (0..n).find(|&i| {
        !(g.centre[i].iter().all(|v| v.is_finite())
            && g.factor[i].iter().flatten().all(|v| v.is_finite()))
    }) {
        return Err(Error::input(format!(
            "3D Gaussian {i} has a NaN or infinite centre or covariance factor"
        )));
    }
    let cam = Cam::<T>::of(view);
    for i in 0..n {
        check_in_front(view, i, cam.p_in_camera(g.centre[i]))?;
    }
    Ok(n)
}

/// [`project_ewa`] for Gaussians given by a covariance factor:
/// `Sigma' = J W L L^T W^T J^T + 0.3 I` (3DGS Eq. 5 with Eq. 6's
/// `Sigma = L L^T`). Same contract and errors as [`project_ewa`].
pub fn project_ewa_factored<T: Real>(
    view: &CameraView,
    g: &FactoredGaussians<T>,
) -> Result<EwaProjection<T>> {
    let n = validate_factored(view, g)?;
    let cam = Cam::<T>::of(view);
    let out = map_gaussians(n, |i| project_factored_one(&cam, g.centre[i], &g.factor[i]));
    Ok(EwaProjection::gather(out))
}

/// Backward of [`project_ewa_factored`]: gradients of the centres and the
/// factors from those of the screen means and packed covariances (as
/// [`project_ewa_backward`] takes them).
pub fn project_ewa_factored_backward<T: Real>(
    view: &CameraView,
    g: &FactoredGaussians<T>,
    d_mean: &[[T; 2]],
    d_cov: &[[T; 3]],
) -> Result<FactoredGradients<T>> {
    let n = validate_factored(view, g)?;
    if d_mean.len() != n || d_cov.len() != n {
        return Err(Error::input(format!(
            "EWA gradients for {} means and {} covariances, but {n} Gaussians; give one of each per Gaussian",
            d_mean.len(),
            d_cov.len()
        )));
    }
    let cam = Cam::<T>::of(view);
    let out = map_gaussians(n, |i| {
        backward_factored_one(&cam, g.centre[i], &g.factor[i], d_mean[i], d_cov[i])
    });
    let (centre, factor) = out.into_iter().unzip();
    Ok(FactoredGradients { centre, factor })
}

/// Backward of [`project_ewa`]: maps the gradients of the screen means and
/// covariances (packed `[xx, xy, yy]` as in [`EwaProjection::cov`], the
/// off-diagonal entry standing for both `xy` and `yx`) to the centres,
/// log-scales and raw quaternions. Depth gets no gradient (it only orders
/// the splats). Validates as [`project_ewa`] does, and the gradient
/// lengths. Deterministic (element-wise).
pub fn project_ewa_backward<T: Real>(
    view: &CameraView,
    g: &WorldGaussians<T>,
    d_mean: &[[T; 2]],
    d_cov: &[[T; 3]],
) -> Result<EwaGradients<T>> {
    let n = g.validate()?;
    if d_mean.len() != n || d_cov.len() != n {
        return Err(Error::input(format!(
            "EWA gradients for {} means and {} covariances, but {n} Gaussians; give one of each per Gaussian",
            d_mean.len(),
            d_cov.len()
        )));
    }
    if let Some(i) = (0..n).find(|&i| {
        !(d_mean[i].iter().all(|v| v.is_finite()) && d_cov[i].iter().all(|v| v.is_finite()))
    }) {
        return Err(Error::numerical(format!(
            "EWA gradient of Gaussian {i} is NaN or infinite; check the loss upstream"
        )));
    }
    let cam = Cam::<T>::of(view);
    for i in 0..n {
        check_in_front(view, i, cam.p_in_camera(g.centre[i]))?;
    }
    let one = |i: usize| {
        backward_one(
            &cam,
            g.centre[i],
            g.log_scale[i],
            g.rotation[i],
            d_mean[i],
            d_cov[i],
        )
    };
    let out = map_gaussians(n, one);
    let mut grads = EwaGradients {
        centre: Vec::with_capacity(n),
        log_scale: Vec::with_capacity(n),
        rotation: Vec::with_capacity(n),
    };
    for (c, s, r) in out {
        grads.centre.push(c);
        grads.log_scale.push(s);
        grads.rotation.push(r);
    }
    Ok(grads)
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::super::camera::{Camera, CameraKind, SensorFit};
    use super::super::splat::{
        project_isotropic, project_isotropic_backward, splat, splat_backward, splat_covariance,
        splat_covariance_backward, CovarianceGaussians, ScreenGaussians,
    };
    use super::*;
    use crate::optim::{Adam, ParamGroupConfig};
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A camera at (0.3, -4, 1) looking along +Y, turned about its view axis.
    fn camera(kind: CameraKind) -> CameraView {
        Camera {
            kind,
            lens_mm: 50.0,
            sensor_width_mm: 36.0,
            sensor_height_mm: 24.0,
            sensor_fit: SensorFit::Auto,
            ortho_scale: Some(3.0),
            resolution: [64, 48],
            world_from_camera: [
                [0.8, -0.6, 0.0, 0.3],
                [0.0, 0.0, -1.0, -4.0],
                [0.6, 0.8, 0.0, 1.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
            clip_start: 0.1,
            fps: None,
        }
        .view()
        .unwrap()
    }

    fn random_world(n: usize, seed: u64) -> WorldGaussians<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        WorldGaussians {
            centre: (0..n)
                .map(|_| {
                    [
                        0.3 + rng.random_range(-0.8..0.8),
                        rng.random_range(-1.0..1.0),
                        1.0 + rng.random_range(-0.6..0.6),
                    ]
                })
                .collect(),
            log_scale: (0..n)
                .map(|_| [0; 3].map(|_| rng.random_range(-3.0f64..-1.5)))
                .collect(),
            // Deliberately not unit length.
            rotation: (0..n)
                .map(|_| [0; 4].map(|_| rng.random_range(-1.5..1.5)))
                .collect(),
        }
    }

    fn pack(g: &WorldGaussians<f64>) -> Vec<f64> {
        let mut x = Vec::new();
        for i in 0..g.centre.len() {
            x.extend(g.centre[i]);
            x.extend(g.log_scale[i]);
            x.extend(g.rotation[i]);
        }
        x
    }

    fn unpack(x: &[f64]) -> WorldGaussians<f64> {
        let mut g = WorldGaussians {
            centre: vec![],
            log_scale: vec![],
            rotation: vec![],
        };
        for c in x.chunks(10) {
            g.centre.push([c[0], c[1], c[2]]);
            g.log_scale.push([c[3], c[4], c[5]]);
            g.rotation.push([c[6], c[7], c[8], c[9]]);
        }
        g
    }

    fn flat_grads(gr: &EwaGradients<f64>) -> Vec<f64> {
        let mut x = Vec::new();
        for i in 0..gr.centre.len() {
            x.extend(gr.centre[i]);
            x.extend(gr.log_scale[i]);
            x.extend(gr.rotation[i]);
        }
        x
    }

    #[test]
    fn covariance_3d_is_r_s_squared_rt() {
        let ls = [0.1f64.ln(), 0.2f64.ln(), 0.3f64.ln()];
        let id = covariance_3d(ls, [2.0, 0.0, 0.0, 0.0]);
        for i in 0..3 {
            for j in 0..3 {
                let want = if i == j { [0.01, 0.04, 0.09][i] } else { 0.0 };
                assert!((id[i][j] - want).abs() < 1e-15, "{id:?}");
            }
        }
        // 90 degrees about +Z maps local x to world y: the 0.1 axis now
        // lies along y, the 0.2 axis along -x. Length of q does not matter.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let c = covariance_3d(ls, [3.0 * h, 0.0, 0.0, 3.0 * h]);
        assert!((c[0][0] - 0.04).abs() < 1e-15 && (c[1][1] - 0.01).abs() < 1e-15);
        assert!((c[2][2] - 0.09).abs() < 1e-15 && c[0][1].abs() < 1e-15);
    }

    #[test]
    fn orthographic_projection_is_exact() {
        // Orthographic EWA is exact: Sigma' = k^2 P Sigma P^T + 0.3 I with P
        // the first two camera axes (y flipped).
        let v = camera(CameraKind::Orthographic);
        let g = random_world(4, 9);
        let p = project_ewa(&v, &g).unwrap();
        let k = v.px_per_unit;
        let r = v.camera_from_world_rot;
        for i in 0..4 {
            let s = covariance_3d(g.log_scale[i], g.rotation[i]);
            let rows = [r[0], r[1].map(|x| -x)];
            let q = |a: [f64; 3], b: [f64; 3]| {
                (0..3)
                    .map(|m| (0..3).map(|n| a[m] * s[m][n] * b[n]).sum::<f64>())
                    .sum::<f64>()
                    * k
                    * k
            };
            let want = [
                q(rows[0], rows[0]) + 0.3,
                q(rows[0], rows[1]),
                q(rows[1], rows[1]) + 0.3,
            ];
            for c in 0..3 {
                assert!(
                    (p.cov[i][c] - want[c]).abs() < 1e-10,
                    "{:?} {want:?}",
                    p.cov[i]
                );
            }
            let sp = v.project_point(g.centre[i]);
            assert!((p.mean[i][0] - sp[0]).abs() < 1e-12 && (p.depth[i] - sp[2]).abs() < 1e-12);
        }
    }

    #[test]
    fn backward_matches_central_differences() {
        for kind in [CameraKind::Perspective, CameraKind::Orthographic] {
            let v = camera(kind);
            let mut g = random_world(5, 11);
            // One far outside the frustum (t_x / d = 0.6 > 1.3 tan(fov/2)):
            // J is clamped there.
            g.centre.push([0.3 + 2.4 * 0.8, 0.0, 1.0 + 2.4 * 0.6]);
            g.log_scale.push([-2.0, -1.7, -2.3]);
            g.rotation.push([0.3, -0.8, 0.5, 0.1]);
            let n = g.centre.len();
            let mut rng = ChaCha8Rng::seed_from_u64(12);
            let wm: Vec<[f64; 2]> = (0..n)
                .map(|_| [0; 2].map(|_| rng.random_range(-1.0..1.0)))
                .collect();
            let wc: Vec<[f64; 3]> = (0..n)
                .map(|_| [0; 3].map(|_| rng.random_range(-1.0..1.0)))
                .collect();
            let loss = |x: &[f64]| {
                let p = project_ewa(&v, &unpack(x)).unwrap();
                (0..n)
                    .map(|i| {
                        (0..2).map(|c| p.mean[i][c] * wm[i][c]).sum::<f64>()
                            + (0..3).map(|c| p.cov[i][c] * wc[i][c]).sum::<f64>()
                    })
                    .sum::<f64>()
            };
            let gr = project_ewa_backward(&v, &g, &wm, &wc).unwrap();
            let analytic = flat_grads(&gr);
            let numeric = numeric_gradient(&mut |x| loss(x), &pack(&g), 1e-6);
            let err = max_relative_error(&analytic, &numeric);
            assert!(err < 1e-6, "{kind:?} {err}\n{analytic:?}\n{numeric:?}");
            eprintln!("EWA backward vs central differences, {kind:?}: {err:e}");
        }
    }

    #[test]
    fn factored_projection_matches_the_quaternion_form_and_central_differences() {
        for kind in [CameraKind::Perspective, CameraKind::Orthographic] {
            let v = camera(kind);
            let g = random_world(5, 17);
            let mut rng = ChaCha8Rng::seed_from_u64(18);
            // A skinning-like linear map (not a rotation) on each factor.
            let f = FactoredGaussians {
                centre: g.centre.clone(),
                factor: (0..5)
                    .map(|i| {
                        let l = covariance_factor(g.log_scale[i], g.rotation[i]);
                        let a: [[f64; 3]; 3] = std::array::from_fn(|r| {
                            std::array::from_fn(|c| {
                                f64::from(u8::from(r == c)) + rng.random_range(-0.3..0.3)
                            })
                        });
                        std::array::from_fn(|r| {
                            std::array::from_fn(|c| (0..3).map(|k| a[r][k] * l[k][c]).sum())
                        })
                    })
                    .collect(),
            };
            // The identity map gives project_ewa's answer.
            let plain = FactoredGaussians {
                centre: g.centre.clone(),
                factor: (0..5)
                    .map(|i| covariance_factor(g.log_scale[i], g.rotation[i]))
                    .collect(),
            };
            assert_eq!(
                project_ewa_factored(&v, &plain).unwrap(),
                project_ewa(&v, &g).unwrap()
            );
            let dm: Vec<[f64; 2]> = (0..5)
                .map(|_| [0; 2].map(|_| rng.random_range(-1.0..1.0)))
                .collect();
            let dc: Vec<[f64; 3]> = (0..5)
                .map(|_| [0; 3].map(|_| rng.random_range(-1.0..1.0)))
                .collect();
            let loss = |x: &[f64]| {
                let h = FactoredGaussians {
                    centre: x.chunks(12).map(|c| [c[0], c[1], c[2]]).collect(),
                    factor: x
                        .chunks(12)
                        .map(|c| {
                            std::array::from_fn(|r| [c[3 + 3 * r], c[4 + 3 * r], c[5 + 3 * r]])
                        })
                        .collect(),
                };
                let p = project_ewa_factored(&v, &h).unwrap();
                (0..5)
                    .map(|i| {
                        dm[i][0] * p.mean[i][0]
                            + dm[i][1] * p.mean[i][1]
                            + dc[i][0] * p.cov[i][0]
                            + dc[i][1] * p.cov[i][1]
                            + dc[i][2] * p.cov[i][2]
                    })
                    .sum::<f64>()
            };
            let mut x = Vec::new();
            for i in 0..5 {
                x.extend(f.centre[i]);
                f.factor[i].iter().for_each(|r| x.extend(r));
            }
            let gr = project_ewa_factored_backward(&v, &f, &dm, &dc).unwrap();
            let mut analytic = Vec::new();
            for i in 0..5 {
                analytic.extend(gr.centre[i]);
                gr.factor[i].iter().for_each(|r| analytic.extend(r));
            }
            let numeric = numeric_gradient(&mut |x: &[f64]| loss(x), &x, 1e-6);
            let err = max_relative_error(&analytic, &numeric);
            assert!(err < 1e-6, "{kind:?}: relative error {err}");
        }
    }

    #[test]
    fn covariance_factor_backward_matches_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let ls = [0; 3].map(|_| rng.random_range(-2.0..0.0));
        let q = [0; 4].map(|_| rng.random_range(-1.0..1.0));
        let dl: [[f64; 3]; 3] =
            std::array::from_fn(|_| [0; 3].map(|_| rng.random_range(-1.0..1.0)));
        let f = |x: &[f64]| {
            let l = covariance_factor([x[0], x[1], x[2]], [x[3], x[4], x[5], x[6]]);
            (0..3)
                .map(|r| (0..3).map(|c| l[r][c] * dl[r][c]).sum::<f64>())
                .sum::<f64>()
        };
        let x: Vec<f64> = ls.iter().chain(&q).copied().collect();
        let (a_ls, a_q) = covariance_factor_backward(ls, q, &dl);
        let analytic: Vec<f64> = a_ls.iter().chain(&a_q).copied().collect();
        let numeric = numeric_gradient(&mut |x: &[f64]| f(x), &x, 1e-6);
        assert!(max_relative_error(&analytic, &numeric) < 1e-7);
    }

    #[test]
    fn isotropic_case_agrees_with_project_isotropic() {
        let radius = [0.08, 0.12, 0.1];
        let world = |centre: Vec<[f64; 3]>| WorldGaussians {
            log_scale: radius.iter().map(|r: &f64| [r.ln(); 3]).collect(),
            rotation: vec![[0.9, 0.1, -0.3, 0.2]; centre.len()],
            centre,
        };
        // Orthographic: exact agreement everywhere, images and gradients.
        let v = camera(CameraKind::Orthographic);
        let g = world(vec![[0.4, 0.0, 1.1], [0.0, 0.3, 0.8], [0.7, -0.2, 1.3]]);
        let e = project_ewa(&v, &g).unwrap();
        let proj = v.project(&g.centre).unwrap();
        let (mean, depth, scale) = project_isotropic(&v, &proj, &radius).unwrap();
        for i in 0..3 {
            let var = scale[i][0] * scale[i][0] + DILATION_PX2;
            assert!((e.cov[i][0] - var).abs() < 1e-10 && (e.cov[i][2] - var).abs() < 1e-10);
            assert!(e.cov[i][1].abs() < 1e-10);
            assert!((e.mean[i][0] - mean[i][0]).abs() < 1e-12);
            assert!((e.mean[i][1] - mean[i][1]).abs() < 1e-12);
            assert!((e.depth[i] - depth[i]).abs() < 1e-12);
        }
        // Opacity 0.3 < 1 / (255 exp(-4.5)): both splats are cut by alpha
        // alone, not by their (different) binning boxes.
        let colour = vec![[0.9, 0.2, 0.4], [0.1, 0.8, 0.3], [0.3, 0.3, 0.9]];
        let iso = ScreenGaussians {
            mean: mean.clone(),
            depth: depth.clone(),
            scale: scale
                .iter()
                .map(|s| [(s[0] * s[0] + DILATION_PX2).sqrt(); 2])
                .collect(),
            rotation: vec![0.0; 3],
            colour: colour.clone(),
            opacity: vec![0.3; 3],
        };
        let cov = CovarianceGaussians {
            mean: e.mean.clone(),
            depth: e.depth.clone(),
            cov: e.cov.clone(),
            colour,
            opacity: vec![0.3; 3],
        };
        let (w, h) = (v.width, v.height);
        let a = splat(&iso, w, h).unwrap();
        let b = splat_covariance(&cov, w, h).unwrap();
        let diff = a
            .colour
            .iter()
            .zip(&b.colour)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(diff < 1e-12, "{diff}");
        assert!(b.colour.iter().any(|&c| c > 0.1));
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let dc: Vec<f64> = (0..w * h * 3)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let da = vec![0.0; w * h];
        let ga = splat_backward(&iso, &a, &dc, &da).unwrap();
        let gb = splat_covariance_backward(&cov, &b, &dc, &da).unwrap();
        let ca = project_isotropic_backward(&v, &proj, &radius, &ga.mean, &ga.scale).unwrap();
        let cb = project_ewa_backward(&v, &g, &gb.mean, &gb.cov).unwrap();
        let (fa, fb): (Vec<f64>, Vec<f64>) = (
            ca.into_iter().flatten().collect(),
            cb.centre.into_iter().flatten().collect(),
        );
        assert!(max_relative_error(&fa, &fb) < 1e-9, "{fa:?} {fb:?}");
        // The rotation of an isotropic Gaussian has no effect.
        let rot = cb
            .rotation
            .iter()
            .flatten()
            .fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(rot < 1e-9, "{rot}");
        // Perspective, on the optical axis: Sigma' = (r f / d)^2 I + 0.3 I
        // as well; off-axis EWA also stretches radially, by (t_x / d)^2.
        let v = camera(CameraKind::Perspective);
        let on_axis = [0.3, 0.0, 1.0];
        let g = world(vec![on_axis; 3]);
        let e = project_ewa(&v, &g).unwrap();
        let proj = v.project(&g.centre).unwrap();
        let (_, _, scale) = project_isotropic(&v, &proj, &radius).unwrap();
        for i in 0..3 {
            let var = scale[i][0] * scale[i][0] + DILATION_PX2;
            assert!((e.cov[i][0] - var).abs() < 1e-9 && (e.cov[i][2] - var).abs() < 1e-9);
            assert!(e.cov[i][1].abs() < 1e-9);
        }
    }

    #[test]
    fn rejects_bad_input() {
        let v = camera(CameraKind::Perspective);
        let msg = |g: &WorldGaussians<f64>| project_ewa(&v, g).unwrap_err().to_string();
        let mut g = random_world(3, 1);
        g.centre[1][2] = f64::NAN;
        assert!(msg(&g).contains("3D Gaussian 1 has a NaN"), "{}", msg(&g));
        let mut g = random_world(3, 1);
        g.log_scale[2][0] = f64::INFINITY;
        assert!(msg(&g).contains("3D Gaussian 2"));
        let mut g = random_world(3, 1);
        g.log_scale[0][1] = 50.0;
        assert!(msg(&g).contains("log-scale"));
        let mut g = random_world(3, 1);
        g.rotation[0] = [0.0; 4];
        assert!(msg(&g).contains("non-zero quaternion"), "{}", msg(&g));
        let mut g = random_world(3, 1);
        g.rotation.pop();
        assert!(msg(&g).contains("disagree"));
        // Behind the camera (it sits at y = -4 looking along +Y), and just
        // in front of it but nearer than clip_start.
        for y in [-5.0, -3.95] {
            let mut g = random_world(3, 1);
            g.centre[2] = [0.3, y, 1.0];
            assert!(msg(&g).contains("3D Gaussian 2 is at depth"), "{}", msg(&g));
            assert!(project_ewa_backward(&v, &g, &[[0.0; 2]; 3], &[[0.0; 3]; 3]).is_err());
        }
        let g = random_world(3, 1);
        let e = project_ewa_backward(&v, &g, &[[0.0; 2]; 2], &[[0.0; 3]; 3]).unwrap_err();
        assert!(e.to_string().contains("EWA gradients for 2 means"));
        let e = project_ewa_backward(&v, &g, &[[0.0, f64::NAN]; 3], &[[0.0; 3]; 3]).unwrap_err();
        assert!(matches!(e, Error::Numerical(_)));
    }

    #[test]
    fn deterministic_across_thread_counts() {
        let v = camera(CameraKind::Perspective);
        let g = random_world(1500, 21);
        let g32 = WorldGaussians::<f32> {
            centre: g.centre.iter().map(|c| c.map(|x| x as f32)).collect(),
            log_scale: g.log_scale.iter().map(|c| c.map(|x| x as f32)).collect(),
            rotation: g.rotation.iter().map(|c| c.map(|x| x as f32)).collect(),
        };
        let n = g32.centre.len();
        let (w, h) = (v.width, v.height);
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| {
                    let p = project_ewa(&v, &g32).unwrap();
                    let cov = CovarianceGaussians {
                        mean: p.mean.clone(),
                        depth: p.depth.clone(),
                        cov: p.cov.clone(),
                        colour: vec![[0.5, 0.2, 0.8]; n],
                        opacity: vec![0.4; n],
                    };
                    let s = splat_covariance(&cov, w, h).unwrap();
                    let dc = vec![0.3f32; w * h * 3];
                    let da = vec![-0.1f32; w * h];
                    let gs = splat_covariance_backward(&cov, &s, &dc, &da).unwrap();
                    let ge = project_ewa_backward(&v, &g32, &gs.mean, &gs.cov).unwrap();
                    (p, s, gs, ge)
                })
        };
        assert_eq!(run(1), run(2));
    }

    /// Renders `g` (colours and opacities fixed) from every view and returns
    /// the image L2 against `target` (mean over pixels and channels) with
    /// its gradient.
    fn render_loss(
        views: &[CameraView],
        g: &WorldGaussians<f64>,
        colour: &[[f64; 3]],
        opacity: &[f64],
        target: Option<&[Vec<f64>]>,
    ) -> (f64, Vec<Vec<f64>>, EwaGradients<f64>) {
        let n = g.centre.len();
        let mut total = 0.0;
        let mut images = Vec::new();
        let mut grads = EwaGradients {
            centre: vec![[0.0; 3]; n],
            log_scale: vec![[0.0; 3]; n],
            rotation: vec![[0.0; 4]; n],
        };
        for (k, v) in views.iter().enumerate() {
            let p = project_ewa(v, g).unwrap();
            let cov = p.with_appearance(colour.to_vec(), opacity.to_vec());
            let s = splat_covariance(&cov, v.width, v.height).unwrap();
            if let Some(target) = target {
                let m = s.colour.len() as f64;
                let dc: Vec<f64> = s
                    .colour
                    .iter()
                    .zip(&target[k])
                    .map(|(a, b)| 2.0 * (a - b) / m)
                    .collect();
                total += s
                    .colour
                    .iter()
                    .zip(&target[k])
                    .map(|(a, b)| (a - b) * (a - b))
                    .sum::<f64>()
                    / m;
                let gs =
                    splat_covariance_backward(&cov, &s, &dc, &vec![0.0; s.alpha.len()]).unwrap();
                let ge = project_ewa_backward(v, g, &gs.mean, &gs.cov).unwrap();
                for i in 0..n {
                    for c in 0..3 {
                        grads.centre[i][c] += ge.centre[i][c];
                        grads.log_scale[i][c] += ge.log_scale[i][c];
                    }
                    for c in 0..4 {
                        grads.rotation[i][c] += ge.rotation[i][c];
                    }
                }
            }
            images.push(s.colour);
        }
        (total, images, grads)
    }

    /// Recovers the centres, scales and rotations of three anisotropic,
    /// rotated 3D Gaussians from their images in three perspective views by
    /// Adam on the image L2 (colours and opacities known).
    #[test]
    fn recovers_anisotropic_gaussians_from_images() {
        let views: Vec<CameraView> = [0.0, 60.0, 120.0]
            .iter()
            .map(|&yaw| {
                let mut c = Camera::model_sheet(yaw, [0.0, 0.0, 1.0], 2.5, 2.0, [48, 48]);
                c.kind = CameraKind::Perspective;
                c.view().unwrap()
            })
            .collect();
        let truth = WorldGaussians {
            centre: vec![[-0.25, 0.05, 1.15], [0.2, -0.1, 1.0], [0.0, 0.15, 0.8]],
            log_scale: vec![
                [0.18f64.ln(), 0.06f64.ln(), 0.09f64.ln()],
                [0.07f64.ln(), 0.2f64.ln(), 0.08f64.ln()],
                [0.1f64.ln(), 0.08f64.ln(), 0.22f64.ln()],
            ],
            rotation: vec![
                [0.9, 0.3, -0.2, 0.25],
                [0.7, -0.1, 0.5, 0.4],
                [0.8, 0.4, 0.3, -0.3],
            ],
        };
        let colour = vec![[0.95, 0.2, 0.1], [0.1, 0.9, 0.2], [0.15, 0.25, 0.95]];
        let opacity = vec![0.8, 0.8, 0.8];
        let (_, target, _) = render_loss(&views, &truth, &colour, &opacity, None);
        let mut g = truth.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(77);
        for i in 0..3 {
            for c in 0..3 {
                g.centre[i][c] += rng.random_range(-0.06..0.06);
                g.log_scale[i][c] += rng.random_range(-0.3..0.3);
            }
            for c in 0..4 {
                g.rotation[i][c] += rng.random_range(-0.25..0.25);
            }
        }
        let mut adam = Adam::new(vec![
            ParamGroupConfig::new("centre", 2e-3),
            ParamGroupConfig::new("log_scale", 1e-2),
            ParamGroupConfig::new("rotation", 1e-2),
        ])
        .unwrap();
        let (first, ..) = render_loss(&views, &g, &colour, &opacity, Some(&target));
        let mut last = first;
        for _ in 0..600 {
            let (loss, _, gr) = render_loss(&views, &g, &colour, &opacity, Some(&target));
            last = loss;
            let mut flat = |v: &mut Vec<[f64; 3]>, d: &[[f64; 3]], group| {
                let mut p: Vec<f64> = v.iter().flatten().copied().collect();
                let d: Vec<f64> = d.iter().flatten().copied().collect();
                adam.step(group, &mut p, &d).unwrap();
                for (o, c) in v.iter_mut().zip(p.chunks(3)) {
                    *o = [c[0], c[1], c[2]];
                }
            };
            flat(&mut g.centre, &gr.centre, 0);
            flat(&mut g.log_scale, &gr.log_scale, 1);
            let mut p: Vec<f64> = g.rotation.iter().flatten().copied().collect();
            let d: Vec<f64> = gr.rotation.iter().flatten().copied().collect();
            adam.step(2, &mut p, &d).unwrap();
            for (o, c) in g.rotation.iter_mut().zip(p.chunks(4)) {
                *o = [c[0], c[1], c[2], c[3]];
            }
        }
        eprintln!("EWA recovery: image L2 {first:e} -> {last:e}");
        assert!(last < first * 1e-5, "loss {first:e} -> {last:e}");
        for i in 0..3 {
            let dc = (0..3)
                .map(|c| (g.centre[i][c] - truth.centre[i][c]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(dc < 1e-4, "Gaussian {i}: centre off by {dc}");
            eprintln!("Gaussian {i}: centre error {dc:e} m");
            let s = covariance_3d(g.log_scale[i], g.rotation[i]);
            let t = covariance_3d(truth.log_scale[i], truth.rotation[i]);
            let (mut num, mut den) = (0.0, 0.0);
            for r in 0..3 {
                for c in 0..3 {
                    num += (s[r][c] - t[r][c]).powi(2);
                    den += t[r][c] * t[r][c];
                }
            }
            let rel = (num / den).sqrt();
            assert!(rel < 1e-2, "Gaussian {i}: covariance off by {rel}");
            eprintln!("Gaussian {i}: relative covariance error {rel:e}");
        }
    }

    /// Timing, not a test: `cargo test -p limber-core --lib
    /// render::ewa::tests::timing -- --ignored --nocapture`. EWA projection,
    /// covariance splat and both backwards for 20k Gaussians at 512x512, f32,
    /// beside the isotropic path (projection + `splat`) on the same input.
    #[test]
    #[ignore]
    fn timing() {
        let mut cam = Camera::model_sheet(0.0, [0.0, 0.0, 1.0], 3.0, 2.0, [512, 512]);
        cam.kind = CameraKind::Perspective;
        let v = cam.view().unwrap();
        let n = 20_000;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let g = WorldGaussians::<f32> {
            centre: (0..n)
                .map(|_| [0; 3].map(|_| rng.random_range(-0.6f32..0.6)))
                .map(|c| [c[0], c[1], c[2] + 1.0])
                .collect(),
            log_scale: (0..n)
                .map(|_| [0; 3].map(|_| rng.random_range(-5.0f32..-3.5)))
                .collect(),
            rotation: (0..n)
                .map(|_| [0; 4].map(|_| rng.random_range(-1.0f32..1.0)))
                .collect(),
        };
        let colour = vec![[0.6f32, 0.4, 0.2]; n];
        let opacity = vec![0.6f32; n];
        let (w, h) = (512, 512);
        let dc = vec![0.1f32; w * h * 3];
        let da = vec![0.1f32; w * h];
        let best = |f: &mut dyn FnMut()| {
            (0..5)
                .map(|_| {
                    let t = std::time::Instant::now();
                    f();
                    t.elapsed().as_secs_f64()
                })
                .fold(f64::INFINITY, f64::min)
        };
        let ewa = best(&mut || {
            let p = project_ewa(&v, &g).unwrap();
            let c = p.with_appearance(colour.clone(), opacity.clone());
            let s = splat_covariance(&c, w, h).unwrap();
            let gs = splat_covariance_backward(&c, &s, &dc, &da).unwrap();
            project_ewa_backward(&v, &g, &gs.mean, &gs.cov).unwrap();
        });
        let radius: Vec<f32> = g.log_scale.iter().map(|l| l[0].exp()).collect();
        let iso = best(&mut || {
            let proj = v.project(&g.centre).unwrap();
            let (mean, depth, scale) = project_isotropic(&v, &proj, &radius).unwrap();
            let sg = ScreenGaussians {
                mean,
                depth,
                scale,
                rotation: vec![0.0; n],
                colour: colour.clone(),
                opacity: opacity.clone(),
            };
            let s = splat(&sg, w, h).unwrap();
            let gs = splat_backward(&sg, &s, &dc, &da).unwrap();
            project_isotropic_backward(&v, &proj, &radius, &gs.mean, &gs.scale).unwrap();
        });
        eprintln!(
            "20k Gaussians, 512x512, forward + backward, {} threads: EWA {:.1} ms, isotropic {:.1} ms, ratio {:.2}",
            rayon::current_num_threads(),
            ewa * 1e3,
            iso * 1e3,
            ewa / iso
        );
    }
}
