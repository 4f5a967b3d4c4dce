//! Silhouette-edge gradients by an antialias pass (nvdiffrast's
//! `antialias`, Laine et al. 2020, section 3.4).
//!
//! Point-sampled rasterisation is piecewise constant in vertex positions, so
//! coverage alone has no gradient. This pass looks at every pair of
//! horizontally or vertically adjacent pixels whose triangle ids differ. The
//! pixel whose surface is in front (`F`; the other is `O`) owns a triangle;
//! if a silhouette edge of that triangle crosses the segment between the two
//! pixel centres, at distance `d` in [0, 1] from `F`'s centre, the colours
//! are blended as if that edge cut the pixels' footprints:
//!
//! ```text
//! d >= 0.5:  O += (d - 0.5) (F - O)      (F's surface spills into O)
//! d <  0.5:  F += (0.5 - d) (O - F)      (F's pixel is partly uncovered)
//! ```
//!
//! which is continuous in `d` and moves coverage linearly with the edge, so
//! the gradient reaches the edge's two vertices. An edge is a silhouette
//! edge when it borders one triangle, more than two (non-manifold), or two
//! triangles facing opposite ways on screen. Where the segment first crosses
//! an interior edge, the search walks into the neighbouring triangle and
//! continues (at most 32 triangles), so thin rim triangles that cover no
//! pixel centre still yield their silhouette edge. Horizontal pairs consider only
//! edges closer to vertical (`|dx| <= |dy|`), vertical pairs the others, so
//! each edge is blended along one axis. All blend terms are computed from
//! the input colours and added, so the pass is linear in the colours.
//!
//! Cost: a cheap id comparison per pixel pair plus edge tests only where ids
//! differ, i.e. it grows with the silhouette length.

use std::collections::HashMap;

use rayon::prelude::*;

use super::raster::{check_mesh, Raster, ScreenVertices, NO_TRIANGLE};
use crate::error::{Error, Result};
use crate::real::Real;

/// Marker for an edge with no neighbour.
const BOUNDARY: u32 = u32::MAX;
/// Marker for an edge shared by more than two triangles.
const NON_MANIFOLD: u32 = u32::MAX - 1;
/// Most triangles the antialias walk crosses between two pixel centres.
const MAX_WALK: usize = 32;

/// For each triangle edge `k` (corners `k`, `k + 1 mod 3`), the triangle on
/// the other side. Built once per mesh topology.
#[derive(Debug, Clone, PartialEq)]
pub struct EdgeTopology {
    opposite: Vec<[u32; 3]>,
}

impl EdgeTopology {
    /// Builds the edge adjacency of `triangles` over `vertex_count` vertices.
    pub fn new(triangles: &[[u32; 3]], vertex_count: usize) -> Result<Self> {
        if let Some(t) = triangles
            .iter()
            .position(|tri| tri.iter().any(|&v| v as usize >= vertex_count))
        {
            return Err(Error::input(format!(
                "triangle {t} refers to vertex {:?}, but the mesh has only {vertex_count} vertices",
                triangles[t]
            )));
        }
        let mut first: HashMap<(u32, u32), (u32, u8, u32)> =
            HashMap::with_capacity(triangles.len() * 2);
        for (t, tri) in triangles.iter().enumerate() {
            for k in 0..3 {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                let key = (a.min(b), a.max(b));
                first
                    .entry(key)
                    .and_modify(|e| e.2 += 1)
                    .or_insert((t as u32, k as u8, 1));
            }
        }
        let mut opposite = vec![[BOUNDARY; 3]; triangles.len()];
        let mut pending: HashMap<(u32, u32), (u32, u8)> = HashMap::new();
        for (t, tri) in triangles.iter().enumerate() {
            for k in 0..3 {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                let key = (a.min(b), a.max(b));
                let count = first.get(&key).map_or(1, |e| e.2);
                if count > 2 {
                    opposite[t][k] = NON_MANIFOLD;
                } else if count == 2 {
                    if let Some((t0, k0)) = pending.remove(&key) {
                        opposite[t][k] = t0;
                        opposite[t0 as usize][k0 as usize] = t as u32;
                    } else {
                        pending.insert(key, (t as u32, k as u8));
                    }
                }
            }
        }
        Ok(Self { opposite })
    }

    /// Number of triangles this topology was built for.
    pub fn triangle_count(&self) -> usize {
        self.opposite.len()
    }
}

/// One blend between two adjacent pixels: `colour[target] += alpha *
/// (colour[source] - colour[target])`, caused by edge `edge` of triangle
/// `tri` crossing the pixel pair along `axis` (0: horizontal pair).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AntialiasEvent<T> {
    pub target: u32,
    pub source: u32,
    pub alpha: T,
    tri: u32,
    edge: u8,
    axis: u8,
    /// +1 when `O` lies at the larger coordinate of `F`.
    direction: i8,
    /// `d alpha / d d`: +1 when the edge lies past the midpoint, else -1.
    alpha_slope: i8,
    /// The pixel-centre line the edge crosses (`y` for horizontal pairs).
    cross_line: T,
}

/// The blends of one antialias pass; they depend only on the raster and the
/// screen vertices, so one set serves every image rendered from them.
#[derive(Debug, Clone, PartialEq)]
pub struct AntialiasEvents<T> {
    pub width: usize,
    pub height: usize,
    pub events: Vec<AntialiasEvent<T>>,
}

fn signed_area<T: Real>(v: &[[T; 3]; 3]) -> T {
    (v[1][0] - v[0][0]) * (v[2][1] - v[0][1]) - (v[1][1] - v[0][1]) * (v[2][0] - v[0][0])
}

fn is_silhouette<T: Real>(
    screen: &ScreenVertices<T>,
    triangles: &[[u32; 3]],
    topo: &EdgeTopology,
    t: usize,
    k: usize,
) -> bool {
    match topo.opposite[t][k] {
        BOUNDARY | NON_MANIFOLD => true,
        n => {
            let vt = triangles[t].map(|i| screen.xyz[i as usize]);
            let vn = triangles[n as usize].map(|i| screen.xyz[i as usize]);
            if vn.iter().any(|c| c[2] <= screen.near) {
                return true;
            }
            let (at, an) = (signed_area(&vt), signed_area(&vn));
            // Consistently wound neighbours have equal signs on the same
            // side; opposite signs mean the surface folds away here.
            at * an <= T::zero()
        }
    }
}

/// Where edge `(a, b)` crosses the line `coord[1 - axis] = line`, as the
/// coordinate along `axis`, or `None` when it does not cross.
#[inline(always)]
fn crossing<T: Real>(a: [T; 3], b: [T; 3], axis: usize, line: T) -> Option<T> {
    let o = 1 - axis;
    if (a[o] < line) == (b[o] < line) {
        return None;
    }
    let t = (line - a[o]) / (b[o] - a[o]);
    Some(a[axis] + t * (b[axis] - a[axis]))
}

#[allow(clippy::too_many_arguments)]
fn pair_event<T: Real>(
    raster: &Raster<T>,
    screen: &ScreenVertices<T>,
    triangles: &[[u32; 3]],
    topo: &EdgeTopology,
    p0: usize,
    p1: usize,
    axis: usize,
) -> Option<AntialiasEvent<T>> {
    let (t0, t1) = (raster.triangle[p0], raster.triangle[p1]);
    if t0 == t1 {
        return None;
    }
    let p0_front = t1 == NO_TRIANGLE || (t0 != NO_TRIANGLE && raster.depth[p0] <= raster.depth[p1]);
    let (front, other, direction) = if p0_front {
        (p0, p1, 1i8)
    } else {
        (p1, p0, -1i8)
    };
    let tri = raster.triangle[front] as usize;
    let w = raster.width;
    let half = T::of(0.5);
    let (fx, fy) = (
        T::of((front % w) as f64) + half,
        T::of((front / w) as f64) + half,
    );
    let (front_centre, cross_line) = if axis == 0 { (fx, fy) } else { (fy, fx) };
    // Walk from F's triangle along the segment towards O: a crossed
    // interior edge leads into its neighbour (thin rim triangles often cover
    // no pixel centre), until a silhouette edge is crossed. Bounded walk.
    let mut tri = tri;
    let mut came_from: Option<usize> = None;
    let mut d_prev = T::neg_infinity();
    for _ in 0..MAX_WALK {
        let corners = triangles[tri];
        let mut next: Option<(usize, T)> = None;
        for k in 0..3 {
            if came_from == Some(k) {
                continue;
            }
            let a = screen.xyz[corners[k] as usize];
            let b = screen.xyz[corners[(k + 1) % 3] as usize];
            let Some(c) = crossing(a, b, axis, cross_line) else {
                continue;
            };
            let d = (c - front_centre) * T::of(direction as f64);
            if d < T::zero() || d > T::one() || d < d_prev {
                continue;
            }
            if !is_silhouette(screen, triangles, topo, tri, k) {
                next = Some((k, d));
                continue;
            }
            let (dx, dy) = ((b[0] - a[0]).abs(), (b[1] - a[1]).abs());
            if (axis == 0) != (dx <= dy) {
                // The other pair direction resolves this edge.
                return None;
            }
            let (target, source, alpha, alpha_slope) = if d >= half {
                (other, front, d - half, 1i8)
            } else {
                (front, other, half - d, -1i8)
            };
            return Some(AntialiasEvent {
                target: target as u32,
                source: source as u32,
                alpha,
                tri: tri as u32,
                edge: k as u8,
                axis: axis as u8,
                direction,
                alpha_slope,
                cross_line,
            });
        }
        let (k, d) = next?;
        let n = topo.opposite[tri][k] as usize;
        let (va, vb) = (corners[k], corners[(k + 1) % 3]);
        let nc = triangles[n];
        came_from = (0..3).find(|&j| {
            let (x, y) = (nc[j], nc[(j + 1) % 3]);
            (x == va && y == vb) || (x == vb && y == va)
        });
        tri = n;
        d_prev = d;
    }
    None
}

/// Finds the blends of the antialias pass (module doc). Rows are scanned in
/// parallel and their events concatenated in row order (deterministic).
pub fn antialias_events<T: Real>(
    raster: &Raster<T>,
    screen: &ScreenVertices<T>,
    triangles: &[[u32; 3]],
    topo: &EdgeTopology,
) -> Result<AntialiasEvents<T>> {
    check_mesh(screen, triangles)?;
    if topo.triangle_count() != triangles.len() {
        return Err(Error::input(format!(
            "edge topology was built for {} triangles, the mesh has {}; build it from this mesh",
            topo.triangle_count(),
            triangles.len()
        )));
    }
    if raster.width != screen.width || raster.height != screen.height {
        return Err(Error::input(
            "raster and screen vertices have different image sizes; rasterise these vertices",
        ));
    }
    if let Some(p) = raster
        .triangle
        .iter()
        .position(|&t| t != NO_TRIANGLE && t as usize >= triangles.len())
    {
        return Err(Error::input(format!(
            "raster pixel {p} names a triangle the mesh does not have; rasterise this mesh again"
        )));
    }
    let (w, h) = (raster.width, raster.height);
    let rows: Vec<Vec<AntialiasEvent<T>>> = (0..h)
        .into_par_iter()
        .map(|iy| {
            let mut out = Vec::new();
            for ix in 0..w {
                let p = iy * w + ix;
                // Cheap id test first: interior pairs never reach pair_event.
                if ix + 1 < w && raster.triangle[p] != raster.triangle[p + 1] {
                    out.extend(pair_event(raster, screen, triangles, topo, p, p + 1, 0));
                }
                if iy + 1 < h && raster.triangle[p] != raster.triangle[p + w] {
                    out.extend(pair_event(raster, screen, triangles, topo, p, p + w, 1));
                }
            }
            out
        })
        .collect();
    Ok(AntialiasEvents {
        width: w,
        height: h,
        events: rows.into_iter().flatten().collect(),
    })
}

fn check_image<T: Real>(
    events: &AntialiasEvents<T>,
    image: &[T],
    channels: usize,
    what: &str,
) -> Result<()> {
    if channels == 0 || image.len() != events.width * events.height * channels {
        return Err(Error::input(format!(
            "{what} has {} values; expected {}x{} pixels x {channels} channels (channels >= 1)",
            image.len(),
            events.width,
            events.height
        )));
    }
    Ok(())
}

/// Applies the antialias blends to an image (`channels` values per pixel).
pub fn antialias<T: Real>(
    colour: &[T],
    channels: usize,
    events: &AntialiasEvents<T>,
) -> Result<Vec<T>> {
    check_image(events, colour, channels, "colour image")?;
    let mut out = colour.to_vec();
    for e in &events.events {
        let (t, s) = (e.target as usize * channels, e.source as usize * channels);
        for c in 0..channels {
            out[t + c] += e.alpha * (colour[s + c] - colour[t + c]);
        }
    }
    Ok(out)
}

/// Backward of [`antialias`]: returns `(d_colour, d_screen)`, the gradients
/// with respect to the input image and to the screen vertices (through the
/// edge crossings). Events are visited in order, so it is deterministic.
pub fn antialias_backward<T: Real>(
    colour: &[T],
    channels: usize,
    events: &AntialiasEvents<T>,
    screen: &ScreenVertices<T>,
    triangles: &[[u32; 3]],
    d_out: &[T],
) -> Result<(Vec<T>, Vec<[T; 3]>)> {
    check_image(events, colour, channels, "colour image")?;
    check_image(events, d_out, channels, "output gradient")?;
    check_mesh(screen, triangles)?;
    if let Some(e) = events
        .events
        .iter()
        .find(|e| e.tri as usize >= triangles.len())
    {
        return Err(Error::input(format!(
            "antialias event names triangle {}, which the mesh does not have",
            e.tri
        )));
    }
    let mut d_colour = d_out.to_vec();
    let mut d_screen = vec![[T::zero(); 3]; screen.xyz.len()];
    for e in &events.events {
        let (t, s) = (e.target as usize * channels, e.source as usize * channels);
        let mut d_alpha = T::zero();
        for c in 0..channels {
            let g = d_out[t + c];
            d_colour[t + c] -= e.alpha * g;
            d_colour[s + c] += e.alpha * g;
            d_alpha += g * (colour[s + c] - colour[t + c]);
        }
        // alpha = slope * (d - 1/2) and d = direction * (crossing - centre).
        let d_cross = d_alpha * T::of(e.alpha_slope as f64) * T::of(e.direction as f64);
        let corners = triangles[e.tri as usize];
        let ia = corners[e.edge as usize] as usize;
        let ib = corners[(e.edge as usize + 1) % 3] as usize;
        let (a, b) = (screen.xyz[ia], screen.xyz[ib]);
        let m = e.axis as usize;
        let o = 1 - m;
        // crossing = a_m + t (b_m - a_m), t = (line - a_o) / (b_o - a_o):
        // d/da_m = 1 - t, d/db_m = t, d/da_o = -s (1 - t), d/db_o = -s t
        // with slope s = (b_m - a_m) / (b_o - a_o).
        let t_par = (e.cross_line - a[o]) / (b[o] - a[o]);
        let slope = (b[m] - a[m]) / (b[o] - a[o]);
        d_screen[ia][m] += d_cross * (T::one() - t_par);
        d_screen[ib][m] += d_cross * t_par;
        d_screen[ia][o] -= d_cross * slope * (T::one() - t_par);
        d_screen[ib][o] -= d_cross * slope * t_par;
    }
    Ok((d_colour, d_screen))
}

#[cfg(test)]
mod tests {
    use super::super::raster::{rasterize, tests::random_soup};
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn square(x0: f64, y0: f64, side: f64) -> (ScreenVertices<f64>, Vec<[u32; 3]>) {
        let xyz = vec![
            [x0, y0, 2.0],
            [x0 + side, y0, 2.0],
            [x0 + side, y0 + side, 2.0],
            [x0, y0 + side, 2.0],
        ];
        (
            ScreenVertices {
                width: 24,
                height: 24,
                perspective: false,
                near: 0.0,
                xyz,
            },
            vec![[0, 1, 2], [0, 2, 3]],
        )
    }

    fn coverage_sum(s: &ScreenVertices<f64>, tris: &[[u32; 3]]) -> f64 {
        let r = rasterize(s, tris).unwrap();
        let topo = EdgeTopology::new(tris, s.xyz.len()).unwrap();
        let ev = antialias_events(&r, s, tris, &topo).unwrap();
        antialias(&r.coverage(), 1, &ev).unwrap().iter().sum()
    }

    #[test]
    fn antialiased_coverage_of_a_square_is_its_area() {
        // An axis-aligned square's vertical edges are resolved by horizontal
        // pairs and horizontal edges by vertical pairs, so the blended
        // coverage equals the area up to the four corner pixels (each blend
        // is one-dimensional, so a corner misses the product of its two
        // fractional overlaps, at most 1/4); the diagonal is interior.
        for (x0, y0, side) in [(3.3, 4.7, 10.2), (5.8, 2.1, 7.45)] {
            let (s, tris) = square(x0, y0, side);
            let total = coverage_sum(&s, &tris);
            assert!(
                (total - side * side).abs() < 0.25,
                "{total} vs {}",
                side * side
            );
            // d area / d (right edge x) = side: known-answer gradient.
            let r = rasterize(&s, &tris).unwrap();
            let topo = EdgeTopology::new(&tris, 4).unwrap();
            let ev = antialias_events(&r, &s, &tris, &topo).unwrap();
            let cov = r.coverage();
            let (_, d_screen) =
                antialias_backward(&cov, 1, &ev, &s, &tris, &vec![1.0; 24 * 24]).unwrap();
            // Corners again cost at most one pixel of edge length.
            assert!(
                (d_screen[1][0] + d_screen[2][0] - side).abs() < 1.0,
                "{d_screen:?}"
            );
            assert!(
                (d_screen[0][0] + d_screen[3][0] + side).abs() < 1.0,
                "{d_screen:?}"
            );
            assert!(
                (d_screen[2][1] + d_screen[3][1] - side).abs() < 1.0,
                "{d_screen:?}"
            );
            // Translation moves coverage without changing it.
            let tx: f64 = d_screen.iter().map(|g| g[0]).sum();
            assert!(tx.abs() < 1e-9, "{tx}");
        }
    }

    /// Welded UV sphere of radius 1: one vertex per pole, outward winding.
    pub(crate) fn uv_sphere(lat: usize, lon: usize) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let mut xyz = vec![[0.0, 0.0, 1.0]];
        for i in 1..lat {
            let th = std::f64::consts::PI * i as f64 / lat as f64;
            for j in 0..lon {
                let ph = 2.0 * std::f64::consts::PI * j as f64 / lon as f64;
                xyz.push([th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()]);
            }
        }
        xyz.push([0.0, 0.0, -1.0]);
        let south = (xyz.len() - 1) as u32;
        let ring = |i: usize, j: usize| (1 + (i - 1) * lon + j % lon) as u32;
        let mut tris = Vec::new();
        for j in 0..lon {
            tris.push([0, ring(1, j), ring(1, j + 1)]);
            tris.push([south, ring(lat - 1, j + 1), ring(lat - 1, j)]);
        }
        for i in 1..lat - 1 {
            for j in 0..lon {
                let (a, b, cc, d) = (
                    ring(i, j),
                    ring(i, j + 1),
                    ring(i + 1, j + 1),
                    ring(i + 1, j),
                );
                tris.push([a, d, cc]);
                tris.push([a, cc, b]);
            }
        }
        (xyz, tris)
    }

    #[test]
    fn sphere_silhouette_gradient_is_the_disc_perimeter() {
        // A fine UV sphere seen orthographically is a disc of radius R px.
        // Growing the screen radius by dR adds 2 pi R dR of coverage, so the
        // AA gradient along the radial direction must sum to 2 pi R. Rim
        // triangles are slivers that cover no pixel centre: this needs the
        // walk across interior edges (without it, most events are lost).
        let (lat, lon, radius, c) = (48usize, 96usize, 40.0, 50.0);
        let (sphere_xyz, tris) = uv_sphere(lat, lon);
        let xyz: Vec<[f64; 3]> = sphere_xyz
            .iter()
            .map(|&[x, y, z]| [c + radius * x, c - radius * z, 5.0 + radius * y])
            .collect();
        let s = ScreenVertices {
            width: 100,
            height: 100,
            perspective: false,
            near: 0.0,
            xyz,
        };
        let r = rasterize(&s, &tris).unwrap();
        let topo = EdgeTopology::new(&tris, s.xyz.len()).unwrap();
        let ev = antialias_events(&r, &s, &tris, &topo).unwrap();
        let cov = r.coverage();
        let (_, g) = antialias_backward(&cov, 1, &ev, &s, &tris, &vec![1.0; 100 * 100]).unwrap();
        let radial: f64 = g
            .iter()
            .zip(&s.xyz)
            .map(|(g, v)| (g[0] * (v[0] - c) + g[1] * (v[1] - c)) / radius)
            .sum();
        let perimeter = 2.0 * std::f64::consts::PI * radius;
        assert!(
            (radial - perimeter).abs() < 0.05 * perimeter,
            "{radial} vs {perimeter}"
        );
        let total: f64 = antialias(&cov, 1, &ev).unwrap().iter().sum();
        let area = std::f64::consts::PI * radius * radius;
        assert!((total - area).abs() < 0.01 * area, "{total} vs {area}");
    }

    #[test]
    fn topology_finds_neighbours_and_boundaries() {
        let topo = EdgeTopology::new(&[[0, 1, 2], [0, 2, 3], [0, 2, 4], [5, 6, 7]], 8).unwrap();
        // Edge (0,1) of triangle 0 is a boundary; edge (2,0) is shared by
        // three triangles (non-manifold).
        assert_eq!(topo.opposite[0][0], BOUNDARY);
        assert_eq!(topo.opposite[0][2], NON_MANIFOLD);
        let topo = EdgeTopology::new(&[[0, 1, 2], [0, 2, 3]], 4).unwrap();
        assert_eq!(topo.opposite[0][2], 1);
        assert_eq!(topo.opposite[1][0], 0);
        assert!(EdgeTopology::new(&[[0, 1, 9]], 4).is_err());
    }

    #[test]
    fn backward_matches_central_differences() {
        let (w, h, ch) = (22, 19, 2);
        let (screen, tris) = random_soup(7, w, h, 31, true);
        let topo = EdgeTopology::new(&tris, screen.xyz.len()).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let colour: Vec<f64> = (0..w * h * ch)
            .map(|_| rng.random_range(0.0..1.0))
            .collect();
        let weights: Vec<f64> = (0..w * h * ch)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let r = rasterize(&screen, &tris).unwrap();
        let ev = antialias_events(&r, &screen, &tris, &topo).unwrap();
        assert!(ev.events.len() > 20);
        let (d_col, d_screen) =
            antialias_backward(&colour, ch, &ev, &screen, &tris, &weights).unwrap();
        let loss = |s: &ScreenVertices<f64>, c: &[f64]| {
            let r2 = rasterize(s, &tris).unwrap();
            assert_eq!(r2.triangle, r.triangle);
            let ev2 = antialias_events(&r2, s, &tris, &topo).unwrap();
            assert_eq!(ev2.events.len(), ev.events.len());
            antialias(c, ch, &ev2)
                .unwrap()
                .iter()
                .zip(&weights)
                .map(|(x, y)| x * y)
                .sum::<f64>()
        };
        let num_c = numeric_gradient(&mut |c| loss(&screen, c), &colour, 1e-6);
        assert!(max_relative_error(&d_col, &num_c) < 1e-8);
        let x0: Vec<f64> = screen.xyz.iter().flatten().copied().collect();
        let num_x = numeric_gradient(
            &mut |x| {
                let mut s = screen.clone();
                for (i, v) in s.xyz.iter_mut().enumerate() {
                    *v = [x[3 * i], x[3 * i + 1], x[3 * i + 2]];
                }
                loss(&s, &colour)
            },
            &x0,
            1e-7,
        );
        let flat: Vec<f64> = d_screen.iter().flatten().copied().collect();
        assert!(flat.iter().any(|g| g.abs() > 1e-3));
        let err = max_relative_error(&flat, &num_x);
        assert!(err < 1e-5, "{err}");
    }

    #[test]
    fn deterministic_across_thread_counts() {
        let (screen, tris) = random_soup(150, 64, 40, 9, true);
        let topo = EdgeTopology::new(&tris, screen.xyz.len()).unwrap();
        let run = |n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .unwrap()
                .install(|| {
                    let r = rasterize(&screen, &tris).unwrap();
                    let ev = antialias_events(&r, &screen, &tris, &topo).unwrap();
                    let cov = r.coverage();
                    let img = antialias(&cov, 1, &ev).unwrap();
                    let g = antialias_backward(&cov, 1, &ev, &screen, &tris, &vec![1.0; 64 * 40])
                        .unwrap();
                    (img, g)
                })
        };
        assert_eq!(run(1), run(2));
    }
}
