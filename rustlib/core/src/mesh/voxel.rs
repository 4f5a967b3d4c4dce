//! Solid voxelisation robust to open, multi-shell, self-intersecting and
//! inconsistently oriented meshes, by the generalised winding number
//! (Jacobson et al. 2013) evaluated hierarchically (Barill et al. 2018,
//! "Fast winding numbers for soups and clouds").
//!
//! Robustness choices, each for a failure mode of real assets:
//! - seams are welded by position and duplicated faces (a face and its
//!   reversed twin, as double-sided modelling leaves) are kept once, so
//!   UV-split and double-sided shells behave like their clean versions;
//! - the winding number is computed per connected shell and a point is
//!   inside if any shell has `|w| >= 1/2`: inside-out shells count (|w|),
//!   and an inside-out shell cannot cancel an overlapping outward one;
//! - holes: `w` varies smoothly across a hole, so open shells are filled
//!   where they enclose at least half the view (e.g. an open-bottom box).
//!
//! The grid type lives here, not in `volume`: this module only produces
//! occupancy; `volume` may wrap it.

use glam::Vec3;
use rayon::prelude::*;

use super::bvh::Bvh;
use super::topology::{apply_weld, connected_components, weld_by_position};
use super::TriMesh;
use crate::error::{Error, Result};
use crate::job::Job;

/// Opening criterion of the hierarchy: a node is replaced by its dipole when
/// the query is farther than `BETA` times the node's radius (Barill et al.
/// use beta = 2 with order-2 expansions; order 1 with 2.5 keeps the far-field
/// error below ~1e-2, far from the 1/2 threshold).
const BETA: f32 = 2.5;
/// Cells per block edge of the voxeliser's sparse evaluation.
const BLOCK: usize = 8;
/// A block's locally connected surface-free cells share one evaluation when
/// that value is farther than this from the 1/2 threshold.
const MARGIN: f32 = 0.3;
/// Welding tolerance, relative to the bounding-box diagonal.
const WELD_RELATIVE: f32 = 1e-6;

/// Solid occupancy on a regular grid.
#[derive(Debug, Clone, PartialEq)]
pub struct VoxelGrid {
    /// Cells along x, y, z.
    pub dims: [usize; 3],
    /// Centre of cell (0, 0, 0), in the mesh's space.
    pub origin: Vec3,
    /// Cell edge length (cubic cells).
    pub cell: f32,
    /// 1 where the cell centre is inside, 0 outside; x fastest, then y, then z.
    pub occupied: Vec<u8>,
}

impl VoxelGrid {
    /// Flat index of cell (x, y, z).
    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        x + self.dims[0] * (y + self.dims[1] * z)
    }
    /// Centre of cell (x, y, z).
    pub fn cell_center(&self, x: usize, y: usize, z: usize) -> Vec3 {
        self.origin + self.cell * Vec3::new(x as f32, y as f32, z as f32)
    }
    /// Number of occupied cells.
    pub fn occupied_count(&self) -> usize {
        self.occupied.iter().filter(|&&o| o != 0).count()
    }
}

/// Per-node far-field data of one shell's hierarchy.
#[derive(Debug, Clone)]
struct Shell {
    bvh: Bvh,
    /// Area-weighted centroid of each node's triangles.
    centre: Vec<Vec3>,
    /// Sum of vector areas (area times unit normal) of each node's triangles.
    vector_area: Vec<Vec3>,
    /// Squared (BETA x radius), radius = farthest box corner from `centre`.
    open_radius_sq: Vec<f32>,
}

/// Hierarchical generalised winding numbers of a mesh, one per shell.
#[derive(Debug, Clone)]
pub struct WindingNumber {
    shells: Vec<Shell>,
    /// The cleaned mesh (welded, duplicate faces removed) the shells index.
    cleaned: TriMesh,
    /// Triangles of each shell (indices into the cleaned mesh).
    shell_triangles: Vec<Vec<[u32; 3]>>,
    /// Whether each shell is closed: every undirected edge is used as often
    /// a -> b as b -> a, so the boundary of the surface is empty and its
    /// winding number is an integer everywhere (exact by ray crossings).
    closed: Vec<bool>,
    /// Edges of open shells where the surface has a boundary (unbalanced
    /// directed use): holes, and seams of inconsistent orientation.
    open_edges: Vec<[Vec3; 2]>,
}

/// Welds seams and removes duplicated faces (same three vertices in any
/// order, keeping the first), the preprocessing every winding query uses.
fn clean(mesh: &TriMesh) -> Result<TriMesh> {
    let (lo, hi) = mesh.bounds();
    let diag = (hi - lo).length();
    let map = weld_by_position(&mesh.positions, diag * WELD_RELATIVE)?;
    let (welded, _) = apply_weld(mesh, &map)?;
    let mut keys: Vec<([u32; 3], u32)> = welded
        .triangles
        .iter()
        .enumerate()
        .map(|(t, tri)| {
            let mut k = *tri;
            k.sort_unstable();
            (k, t as u32)
        })
        .collect();
    keys.sort_unstable();
    let mut keep = vec![false; welded.triangles.len()];
    for (i, (k, t)) in keys.iter().enumerate() {
        if i == 0 || keys[i - 1].0 != *k {
            keep[*t as usize] = true;
        }
    }
    let triangles: Vec<[u32; 3]> = welded
        .triangles
        .iter()
        .zip(&keep)
        .filter(|(_, &k)| k)
        .map(|(t, _)| *t)
        .collect();
    TriMesh::new(welded.positions, triangles)
}

impl WindingNumber {
    /// Cleans the mesh (see module docs), splits it into shells and builds
    /// each shell's hierarchy with its dipole moments.
    pub fn build(mesh: &TriMesh) -> Result<Self> {
        let cleaned = clean(mesh)?;
        let comps = connected_components(&cleaned);
        let mut per_shell: Vec<Vec<[u32; 3]>> = vec![Vec::new(); comps.count];
        for (t, tri) in cleaned.triangles.iter().enumerate() {
            per_shell[comps.face_label[t] as usize].push(*tri);
        }
        let per_shell: Vec<Vec<[u32; 3]>> =
            per_shell.into_iter().filter(|t| !t.is_empty()).collect();
        let mut shells = Vec::new();
        let mut closed = Vec::new();
        let mut open_edges = Vec::new();
        for tris in &per_shell {
            // Shells share the cleaned vertex array; unused vertices are harmless.
            let shell_mesh = TriMesh {
                positions: cleaned.positions.clone(),
                triangles: tris.clone(),
            };
            shells.push(Shell::build(&shell_mesh));
            // Signed use of every undirected edge: +1 for a -> b with a < b.
            let mut uses: Vec<(u32, u32, i32)> = tris
                .iter()
                .flat_map(|t| (0..3).map(move |k| (t[k], t[(k + 1) % 3])))
                .filter(|(a, b)| a != b)
                .map(|(a, b)| if a < b { (a, b, 1) } else { (b, a, -1) })
                .collect();
            uses.sort_unstable();
            let mut is_closed = true;
            let mut i = 0;
            while i < uses.len() {
                let (a, b) = (uses[i].0, uses[i].1);
                let mut sum = 0;
                while i < uses.len() && uses[i].0 == a && uses[i].1 == b {
                    sum += uses[i].2;
                    i += 1;
                }
                if sum != 0 {
                    is_closed = false;
                    open_edges.push([cleaned.positions[a as usize], cleaned.positions[b as usize]]);
                }
            }
            closed.push(is_closed);
        }
        Ok(Self {
            shells,
            cleaned,
            shell_triangles: per_shell,
            closed,
            open_edges,
        })
    }

    /// Number of shells (connected components after cleaning).
    pub fn shell_count(&self) -> usize {
        self.shells.len()
    }

    /// Signed winding number of each shell at `q` (1 inside an outward
    /// closed shell, -1 inside an inside-out one, 0 outside), written to `out`
    /// (length [`Self::shell_count`]).
    pub fn shell_winding_numbers(&self, q: Vec3, out: &mut [f32]) {
        for (s, o) in self.shells.iter().zip(out.iter_mut()) {
            *o = s.winding(q);
        }
    }

    /// `max over shells |w_shell(q)|`: the inside score; inside iff >= 1/2.
    pub fn inside_score(&self, q: Vec3) -> f32 {
        self.shells
            .iter()
            .map(|s| s.winding(q).abs())
            .fold(0.0, f32::max)
    }

    /// Whether each shell is closed (integer winding numbers).
    pub fn closed_shells(&self) -> &[bool] {
        &self.closed
    }

    /// [`Self::inside_score`] over the open shells only.
    fn open_score(&self, q: Vec3) -> f32 {
        self.shells
            .iter()
            .zip(&self.closed)
            .filter(|(_, &c)| !c)
            .map(|(s, _)| s.winding(q).abs())
            .fold(0.0, f32::max)
    }
}

impl Shell {
    fn build(mesh: &TriMesh) -> Self {
        let bvh = Bvh::build(mesh);
        let n = bvh.nodes.len();
        let mut centre = vec![Vec3::ZERO; n];
        let mut vector_area = vec![Vec3::ZERO; n];
        let mut area = vec![0f32; n];
        let mut open_radius_sq = vec![0f32; n];
        // Children always follow their parent, so a reverse sweep sees
        // children first.
        for i in (0..n).rev() {
            let node = bvh.nodes[i];
            let (mut c, mut va, mut a) = (Vec3::ZERO, Vec3::ZERO, 0f32);
            if node.count > 0 {
                for slot in node.start as usize..(node.start + node.count) as usize {
                    let [p, q, r] = bvh.corners[slot];
                    let cr = 0.5 * (q - p).cross(r - p);
                    let ta = cr.length();
                    c += ta * (p + q + r) / 3.0;
                    va += cr;
                    a += ta;
                }
            } else {
                for ch in [node.start as usize, node.start as usize + 1] {
                    c += area[ch] * centre[ch];
                    va += vector_area[ch];
                    a += area[ch];
                }
            }
            centre[i] = if a > 0.0 {
                c / a
            } else {
                0.5 * (node.lo + node.hi)
            };
            vector_area[i] = va;
            area[i] = a;
            let far = (centre[i] - node.lo).abs().max((node.hi - centre[i]).abs());
            open_radius_sq[i] = (BETA * far.length()).powi(2);
        }
        Self {
            bvh,
            centre,
            vector_area,
            open_radius_sq,
        }
    }

    /// Generalised winding number of this shell at `q`: exact solid angles
    /// near `q`, dipole far field elsewhere.
    fn winding(&self, q: Vec3) -> f32 {
        let mut sum = 0f32;
        let mut stack = [0u32; 96];
        let mut top = 1usize;
        while top > 0 {
            top -= 1;
            let i = stack[top] as usize;
            let d = self.centre[i] - q;
            let d2 = d.length_squared();
            if d2 > self.open_radius_sq[i] {
                // Order-1 term: solid angle of a dipole, N . d / |d|^3.
                sum += self.vector_area[i].dot(d) / (d2 * d2.sqrt());
                continue;
            }
            let node = self.bvh.nodes[i];
            if node.count > 0 {
                for slot in node.start as usize..(node.start + node.count) as usize {
                    sum += solid_angle(&self.bvh.corners[slot], q);
                }
            } else {
                stack[top] = node.start;
                stack[top + 1] = node.start + 1;
                top += 2;
            }
        }
        sum / (4.0 * std::f32::consts::PI)
    }
}

/// Signed solid angle of triangle `tri` seen from `q` (Van Oosterom and
/// Strackee 1983): positive when `q` is behind the counter-clockwise face.
#[inline]
fn solid_angle(tri: &[Vec3; 3], q: Vec3) -> f32 {
    let (a, b, c) = (tri[0] - q, tri[1] - q, tri[2] - q);
    let (la, lb, lc) = (a.length(), b.length(), c.length());
    let num = a.dot(b.cross(c));
    let den = la * lb * lc + a.dot(b) * lc + b.dot(c) * la + c.dot(a) * lb;
    2.0 * num.atan2(den)
}

/// Slow twin of the hierarchy: exact generalised winding number of every
/// shell of the cleaned mesh at `q`, summing every triangle's solid angle in
/// f64; returns `max |w_shell|` like [`WindingNumber::inside_score`].
pub fn inside_score_exact(winding: &WindingNumber, q: Vec3) -> f64 {
    let comps = connected_components(&winding.cleaned);
    let mut w = vec![0f64; comps.count];
    for (t, tri) in winding.cleaned.triangles.iter().enumerate() {
        let c = tri.map(|v| winding.cleaned.positions[v as usize].as_dvec3());
        let (a, b, cc) = (
            c[0] - q.as_dvec3(),
            c[1] - q.as_dvec3(),
            c[2] - q.as_dvec3(),
        );
        let (la, lb, lc) = (a.length(), b.length(), cc.length());
        let num = a.dot(b.cross(cc));
        let den = la * lb * lc + a.dot(b) * lc + b.dot(cc) * la + cc.dot(a) * lb;
        w[comps.face_label[t] as usize] += 2.0 * num.atan2(den) / (4.0 * std::f64::consts::PI);
    }
    w.into_iter().map(f64::abs).fold(0.0, f64::max)
}

/// Grid geometry for [`voxelize`]: `resolution` cells along the longest
/// side of the mesh's bounds, `padding_cells` extra on every side, centred
/// on the bounds.
fn grid_frame(
    mesh: &TriMesh,
    resolution: usize,
    padding_cells: usize,
) -> Result<([usize; 3], Vec3, f32)> {
    if resolution == 0 || resolution > 4096 {
        return Err(Error::input(format!(
            "voxel resolution must be between 1 and 4096 cells, got {resolution}"
        )));
    }
    if padding_cells > 1024 {
        return Err(Error::input(format!(
            "voxel padding must be at most 1024 cells, got {padding_cells}"
        )));
    }
    let (lo, hi) = mesh.bounds();
    let extent = hi - lo;
    let longest = extent.max_element();
    if !(longest > 0.0 && longest.is_finite()) {
        return Err(Error::input(
            "cannot voxelise: the mesh's vertices all coincide (zero extent)",
        ));
    }
    let cell = longest / resolution as f32;
    let mut dims = [0usize; 3];
    for k in 0..3 {
        dims[k] = ((extent[k] / cell).ceil() as usize).clamp(1, resolution) + 2 * padding_cells;
    }
    let total = dims.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d));
    if total.is_none_or(|t| t > 1 << 32) {
        return Err(Error::input(format!(
            "voxel grid {dims:?} is too large; lower the resolution or padding"
        )));
    }
    let size = Vec3::new(dims[0] as f32, dims[1] as f32, dims[2] as f32) * cell;
    let origin = 0.5 * (lo + hi) - 0.5 * size + Vec3::splat(0.5 * cell);
    Ok((dims, origin, cell))
}

/// Solid occupancy of `mesh`: a cell is occupied when its centre's inside
/// score (`max over shells |generalised winding number|`) is at least 1/2.
///
/// Closed shells (every edge used equally often in both directions) have
/// integer winding numbers, computed exactly by signed ray crossings along x
/// for every row of cells at once: triangles are rasterised onto the (y, z)
/// row centres with a watertight tie rule (edge functions evaluated in a
/// canonical vertex order, top-left rule), so a row through a shared edge or
/// vertex is counted once. Self-intersections and nested shells just add.
///
/// Open shells use the hierarchical winding number. Only cells near their
/// surface are evaluated one by one: the grid is cut into 8^3 blocks; in each,
/// cells touched by an open shell's triangle (within half a cell diagonal of
/// its plane, inside its box) are evaluated individually, and each locally
/// connected set of untouched cells shares one evaluation unless that value
/// is within 0.3 of the threshold. Blocks within 8 cells of an open edge,
/// where `w` turns quickly, are evaluated cell by cell.
///
/// Parallel over z slices and blocks (rayon); the result does not depend on
/// the thread count. Reports progress to `job` and stops with
/// `Error::Cancelled` when it is cancelled.
pub fn voxelize(
    mesh: &TriMesh,
    resolution: usize,
    padding_cells: usize,
    job: &Job,
) -> Result<VoxelGrid> {
    let (dims, origin, cell) = grid_frame(mesh, resolution, padding_cells)?;
    job.stage("voxelise: winding-number hierarchy");
    let winding = WindingNumber::build(mesh)?;
    job.checkpoint()?;
    job.stage("voxelise: closed shells");
    let mut occupied = closed_shell_occupancy(&winding, dims, origin, cell, job)?;
    if winding.closed.iter().all(|&c| c) {
        job.set_fraction(1.0);
        return Ok(VoxelGrid {
            dims,
            origin,
            cell,
            occupied,
        });
    }
    job.stage("voxelise: open-shell surface cells");
    let total = dims[0] * dims[1] * dims[2];
    let index = |x: usize, y: usize, z: usize| x + dims[0] * (y + dims[1] * z);
    let to_cell = |p: Vec3| (p - origin) / cell;
    let clamp_range = |lo: f32, hi: f32, k: usize| -> (usize, usize) {
        let a = lo.floor().max(0.0) as usize;
        let b = (hi.ceil().max(0.0) as usize).min(dims[k] - 1);
        (a.min(dims[k] - 1), b)
    };
    let mut surface = vec![false; total];
    let half_diag = 0.5 * 3f32.sqrt();
    for (tris, _) in winding
        .shell_triangles
        .iter()
        .zip(&winding.closed)
        .filter(|(_, &c)| !c)
    {
        for tri in tris {
            let c = tri.map(|v| to_cell(winding.cleaned.positions[v as usize]));
            let lo = c[0].min(c[1]).min(c[2]);
            let hi = c[0].max(c[1]).max(c[2]);
            let (x0, x1) = clamp_range(lo.x - 0.5, hi.x + 0.5, 0);
            let (y0, y1) = clamp_range(lo.y - 0.5, hi.y + 0.5, 1);
            let (z0, z1) = clamp_range(lo.z - 0.5, hi.z + 0.5, 2);
            let n = (c[1] - c[0]).cross(c[2] - c[0]);
            let reach = half_diag * n.length();
            for z in z0..=z1 {
                for y in y0..=y1 {
                    for x in x0..=x1 {
                        let p = Vec3::new(x as f32, y as f32, z as f32);
                        if n.dot(p - c[0]).abs() <= reach {
                            surface[index(x, y, z)] = true;
                        }
                    }
                }
            }
        }
    }
    let bdims = [
        dims[0].div_ceil(BLOCK),
        dims[1].div_ceil(BLOCK),
        dims[2].div_ceil(BLOCK),
    ];
    let block_count = bdims[0] * bdims[1] * bdims[2];
    let mut rim = vec![false; block_count];
    for [a, b] in &winding.open_edges {
        let (ca, cb) = (to_cell(*a), to_cell(*b));
        let reach = BLOCK as f32 + 1.0;
        let lo = (ca.min(cb) - Vec3::splat(reach)).max(Vec3::ZERO);
        let hi = ca.max(cb) + Vec3::splat(reach);
        for bz in (lo.z as usize / BLOCK)..=((hi.z.max(0.0) as usize / BLOCK).min(bdims[2] - 1)) {
            for by in (lo.y as usize / BLOCK)..=((hi.y.max(0.0) as usize / BLOCK).min(bdims[1] - 1))
            {
                for bx in
                    (lo.x as usize / BLOCK)..=((hi.x.max(0.0) as usize / BLOCK).min(bdims[0] - 1))
                {
                    rim[bx + bdims[0] * (by + bdims[1] * bz)] = true;
                }
            }
        }
    }
    job.checkpoint()?;
    job.stage("voxelise: open shells");
    let done = std::sync::atomic::AtomicUsize::new(0);
    let frame = BlockFrame {
        bdims,
        dims,
        origin,
        cell,
    };
    let blocks: Vec<Vec<u8>> = (0..block_count)
        .into_par_iter()
        .map(|b| {
            let r = classify_block(b, &frame, &surface, &occupied, rim[b], &winding);
            let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            if d % 256 == 0 {
                job.step(d, block_count)?;
            }
            Ok(r)
        })
        .collect::<Result<Vec<_>>>()?;
    for (b, vals) in blocks.iter().enumerate() {
        let (bx, by, bz) = (
            b % bdims[0],
            (b / bdims[0]) % bdims[1],
            b / (bdims[0] * bdims[1]),
        );
        let (x0, y0, z0) = (bx * BLOCK, by * BLOCK, bz * BLOCK);
        let (nx, ny, nz) = (
            BLOCK.min(dims[0] - x0),
            BLOCK.min(dims[1] - y0),
            BLOCK.min(dims[2] - z0),
        );
        for z in 0..nz {
            for y in 0..ny {
                let row = index(x0, y0 + y, z0 + z);
                for x in 0..nx {
                    occupied[row + x] |= vals[(z * ny + y) * nx + x];
                }
            }
        }
    }
    job.set_fraction(1.0);
    Ok(VoxelGrid {
        dims,
        origin,
        cell,
        occupied,
    })
}

/// Edge function of the (y, z) projection: twice the signed area of
/// (a, b, s), positive when s is left of a -> b.
#[inline]
fn edge_yz(a: Vec3, b: Vec3, sy: f32, sz: f32) -> f32 {
    (b.y - a.y) * (sz - a.z) - (b.z - a.z) * (sy - a.y)
}

/// Occupancy from the closed shells: exact integer winding numbers by
/// signed crossings along +x of the line through every row of cell centres.
fn closed_shell_occupancy(
    winding: &WindingNumber,
    dims: [usize; 3],
    origin: Vec3,
    cell: f32,
    job: &Job,
) -> Result<Vec<u8>> {
    let pos = &winding.cleaned.positions;
    // Triangles of closed shells bucketed by the z slices their box spans.
    let mut by_slice: Vec<Vec<(u32, [u32; 3])>> = vec![Vec::new(); dims[2]];
    for (shell, (tris, &closed)) in winding
        .shell_triangles
        .iter()
        .zip(&winding.closed)
        .enumerate()
    {
        if !closed {
            continue;
        }
        for tri in tris {
            let zs = tri.map(|v| (pos[v as usize].z - origin.z) / cell);
            let lo = zs[0].min(zs[1]).min(zs[2]).ceil().max(0.0) as usize;
            let hi = zs[0].max(zs[1]).max(zs[2]).floor();
            if hi < 0.0 {
                continue;
            }
            for z in lo..=(hi as usize).min(dims[2] - 1) {
                by_slice[z].push((shell as u32, *tri));
            }
        }
    }
    let shell_count = winding.shells.len();
    let slice_len = dims[0] * dims[1];
    let mut occupied = vec![0u8; slice_len * dims[2]];
    let done = std::sync::atomic::AtomicUsize::new(0);
    occupied
        .par_chunks_mut(slice_len)
        .enumerate()
        .try_for_each(|(z, out)| -> Result<()> {
            let sz = origin.z + z as f32 * cell;
            // (row, x in cell units, shell, winding change)
            let mut events: Vec<(u32, f32, u32, i32)> = Vec::new();
            for &(shell, tri) in &by_slice[z] {
                let p = tri.map(|v| pos[v as usize]);
                let area = edge_yz(p[0], p[1], p[2].y, p[2].z);
                if area == 0.0 {
                    // Edge-on in projection: its neighbours cover the rows.
                    continue;
                }
                // Counter-clockwise in projection; crossing an outward face
                // (normal x > 0, area > 0) along +x leaves the shell.
                let (order, delta) = if area > 0.0 {
                    ([0usize, 1, 2], -1)
                } else {
                    ([0usize, 2, 1], 1)
                };
                let ys = p.map(|q| (q.y - origin.y) / cell);
                let lo = ys[0].min(ys[1]).min(ys[2]).ceil().max(0.0) as usize;
                let hi = ys[0].max(ys[1]).max(ys[2]).floor();
                if hi < 0.0 {
                    continue;
                }
                for y in lo..=(hi as usize).min(dims[1] - 1) {
                    let sy = origin.y + y as f32 * cell;
                    let mut e = [0f32; 3];
                    let mut inside = true;
                    for k in 0..3 {
                        // Edge opposite corner k, from order[k+1] to order[k+2].
                        let (i, j) = (order[(k + 1) % 3], order[(k + 2) % 3]);
                        let (vi, vj) = (tri[i], tri[j]);
                        // Canonical evaluation: the two faces of a shared edge
                        // see exactly opposite values.
                        let v = if vi < vj {
                            edge_yz(p[i], p[j], sy, sz)
                        } else {
                            -edge_yz(p[j], p[i], sy, sz)
                        };
                        let d = if vi < vj { p[j] - p[i] } else { p[i] - p[j] };
                        let forward = vi < vj;
                        // Top-left rule on the edge as this face traverses it.
                        let (dy, dz) = if forward { (d.y, d.z) } else { (-d.y, -d.z) };
                        let top_left = dz < 0.0 || (dz == 0.0 && dy > 0.0);
                        if v < 0.0 || (v == 0.0 && !top_left) {
                            inside = false;
                            break;
                        }
                        e[k] = v;
                    }
                    if !inside {
                        continue;
                    }
                    let sum = e[0] + e[1] + e[2];
                    if !(sum > 0.0) {
                        continue;
                    }
                    let x =
                        (e[0] * p[order[0]].x + e[1] * p[order[1]].x + e[2] * p[order[2]].x) / sum;
                    events.push((y as u32, (x - origin.x) / cell, shell, delta));
                }
            }
            events.sort_unstable_by(|a, b| {
                a.0.cmp(&b.0)
                    .then(a.1.total_cmp(&b.1))
                    .then(a.2.cmp(&b.2))
                    .then(a.3.cmp(&b.3))
            });
            let mut w = vec![0i32; shell_count];
            let mut i = 0;
            while i < events.len() {
                let row = events[i].0 as usize;
                let mut active = 0usize;
                let out_row = &mut out[row * dims[0]..(row + 1) * dims[0]];
                for (x, o) in out_row.iter_mut().enumerate() {
                    while i < events.len() && events[i].0 as usize == row && events[i].1 < x as f32
                    {
                        let (s, d) = (events[i].2 as usize, events[i].3);
                        let before = w[s] != 0;
                        w[s] += d;
                        let after = w[s] != 0;
                        if before && !after {
                            active -= 1;
                        } else if !before && after {
                            active += 1;
                        }
                        i += 1;
                    }
                    *o = u8::from(active > 0);
                }
                // Crossings past the last cell centre: the row is done.
                while i < events.len() && events[i].0 as usize == row {
                    w[events[i].2 as usize] += events[i].3;
                    i += 1;
                }
                for v in w.iter_mut() {
                    *v = 0;
                }
            }
            let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            job.step(d, dims[2])
        })?;
    Ok(occupied)
}

struct BlockFrame {
    bdims: [usize; 3],
    dims: [usize; 3],
    origin: Vec3,
    cell: f32,
}

/// Open-shell occupancy of one block (cells already inside a closed shell
/// are skipped), local layout x fastest over its (clipped) extent.
fn classify_block(
    b: usize,
    f: &BlockFrame,
    surface: &[bool],
    closed_occ: &[u8],
    rim: bool,
    winding: &WindingNumber,
) -> Vec<u8> {
    let (bdims, dims, origin, cell) = (f.bdims, f.dims, f.origin, f.cell);
    let (bx, by, bz) = (
        b % bdims[0],
        (b / bdims[0]) % bdims[1],
        b / (bdims[0] * bdims[1]),
    );
    let (x0, y0, z0) = (bx * BLOCK, by * BLOCK, bz * BLOCK);
    let (nx, ny, nz) = (
        BLOCK.min(dims[0] - x0),
        BLOCK.min(dims[1] - y0),
        BLOCK.min(dims[2] - z0),
    );
    let n = nx * ny * nz;
    let local = |i: usize| (i % nx, (i / nx) % ny, i / (nx * ny));
    let centre = |i: usize| {
        let (x, y, z) = local(i);
        origin + cell * Vec3::new((x0 + x) as f32, (y0 + y) as f32, (z0 + z) as f32)
    };
    let global = |i: usize| {
        let (x, y, z) = local(i);
        (x0 + x) + dims[0] * ((y0 + y) + dims[1] * (z0 + z))
    };
    let inside =
        |i: usize| u8::from(closed_occ[global(i)] == 0 && winding.open_score(centre(i)) >= 0.5);
    let mut out = vec![0u8; n];
    if rim {
        for (i, o) in out.iter_mut().enumerate() {
            *o = inside(i);
        }
        return out;
    }
    // Flood-fill the surface-free cells of the block into local components.
    let mut seen = vec![false; n];
    let mut queue = Vec::with_capacity(n);
    let mut members = Vec::with_capacity(n);
    for seed in 0..n {
        if seen[seed] {
            continue;
        }
        seen[seed] = true;
        if surface[global(seed)] {
            out[seed] = inside(seed);
            continue;
        }
        queue.clear();
        members.clear();
        queue.push(seed);
        while let Some(i) = queue.pop() {
            members.push(i);
            let (x, y, z) = local(i);
            let mut visit = |j: usize| {
                if !seen[j] && !surface[global(j)] {
                    seen[j] = true;
                    queue.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < nx {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - nx);
            }
            if y + 1 < ny {
                visit(i + nx);
            }
            if z > 0 {
                visit(i - nx * ny);
            }
            if z + 1 < nz {
                visit(i + nx * ny);
            }
        }
        if members.iter().all(|&i| closed_occ[global(i)] != 0) {
            continue;
        }
        let s = winding.open_score(centre(seed));
        if (s - 0.5).abs() > MARGIN {
            let v = u8::from(s >= 0.5);
            for &i in &members {
                out[i] = v;
            }
        } else {
            for &i in &members {
                out[i] = inside(i);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::shapes::{concat, cube, open_box, uv_sphere};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Compares a grid with an analytic occupancy, skipping cells whose
    /// centre is within `band` of the analytic surface (where tessellation
    /// and the threshold legitimately differ). Returns mismatches.
    fn mismatches(g: &VoxelGrid, band: f32, signed_distance: impl Fn(Vec3) -> f32) -> usize {
        let mut bad = 0;
        for z in 0..g.dims[2] {
            for y in 0..g.dims[1] {
                for x in 0..g.dims[0] {
                    let d = signed_distance(g.cell_center(x, y, z));
                    if d.abs() > band && (d < 0.0) != (g.occupied[g.index(x, y, z)] != 0) {
                        bad += 1;
                    }
                }
            }
        }
        bad
    }

    fn sphere_sd(c: Vec3, r: f32) -> impl Fn(Vec3) -> f32 {
        move |p| (p - c).length() - r
    }

    fn box_sd(c: Vec3, h: f32) -> impl Fn(Vec3) -> f32 {
        move |p| {
            let q = (p - c).abs() - Vec3::splat(h);
            q.max(Vec3::ZERO).length() + q.max_element().min(0.0)
        }
    }

    #[test]
    fn hierarchy_matches_exact_winding_numbers() {
        let m = concat(&[
            uv_sphere(Vec3::ZERO, 1.0, 32, 16),
            open_box(0.6),
            cube(Vec3::new(1.2, 0.0, 0.0), 0.4, true),
        ]);
        let w = WindingNumber::build(&m).unwrap();
        assert_eq!(w.shell_count(), 3);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut worst = 0f64;
        for _ in 0..300 {
            let q = Vec3::new(
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
            );
            let fast = w.inside_score(q) as f64;
            let exact = inside_score_exact(&w, q);
            worst = worst.max((fast - exact).abs());
        }
        // Order-1 far field: a few percent at worst, an order of magnitude
        // inside the 0.3 margin the voxeliser relies on.
        assert!(worst < 0.04, "worst winding-number error {worst}");
        // Known values: inside the sphere 1, inside the inside-out cube -1,
        // far away 0, centre of the open box 1 - (hole's solid angle)/4pi = 5/6.
        let mut per = [0f32; 3];
        w.shell_winding_numbers(Vec3::ZERO, &mut per);
        assert!(
            (per[0] - 1.0).abs() < 0.04 && (per[1] - 5.0 / 6.0).abs() < 0.04,
            "{per:?}"
        );
        w.shell_winding_numbers(Vec3::new(1.2, 0.0, 0.0), &mut per);
        assert!((per[2] + 1.0).abs() < 0.04, "{per:?}");
        assert_eq!(w.closed_shells(), &[true, false, true]);
        assert!(w.inside_score(Vec3::splat(50.0)) < 1e-3);
    }

    #[test]
    fn scanline_is_watertight_when_rows_pass_through_vertices_and_edges() {
        // Octahedron |x| + |y| + |z| <= 1 on a grid whose cell centres hit
        // every vertex and run along its edges: each row must count each
        // crossing exactly once.
        let positions = vec![Vec3::X, -Vec3::X, Vec3::Y, -Vec3::Y, Vec3::Z, -Vec3::Z];
        let mut triangles = Vec::new();
        for (sx, x) in [(1.0f32, 0u32), (-1.0, 1)] {
            for (sy, y) in [(1.0f32, 2u32), (-1.0, 3)] {
                for (sz, z) in [(1.0f32, 4u32), (-1.0, 5)] {
                    // Outward iff the corner order is counter-clockwise seen from outside.
                    let t = if sx * sy * sz > 0.0 {
                        [x, y, z]
                    } else {
                        [x, z, y]
                    };
                    triangles.push(t);
                }
            }
        }
        let m = TriMesh::new(positions, triangles).unwrap();
        let w = WindingNumber::build(&m).unwrap();
        assert_eq!(w.closed_shells(), &[true]);
        let (dims, origin, cell) = ([17, 17, 17], Vec3::splat(-1.0), 0.125);
        let occ = closed_shell_occupancy(&w, dims, origin, cell, &Job::new()).unwrap();
        let mut checked = 0;
        for z in 0..17 {
            for y in 0..17 {
                for x in 0..17 {
                    let p = origin + cell * Vec3::new(x as f32, y as f32, z as f32);
                    let l1 = p.x.abs() + p.y.abs() + p.z.abs();
                    if (l1 - 1.0).abs() > 1e-4 {
                        assert_eq!(
                            occ[x + 17 * (y + 17 * z)] != 0,
                            l1 < 1.0,
                            "cell {x} {y} {z}"
                        );
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked > 4000);
    }

    #[test]
    fn closed_sphere_and_box_match_analytic_occupancy() {
        let job = Job::new();
        let s = uv_sphere(Vec3::ZERO, 1.0, 96, 48);
        let g = voxelize(&s, 48, 2, &job).unwrap();
        assert_eq!(g.dims, [52, 52, 52]);
        let cell = g.cell;
        assert!((cell - 2.0 / 48.0).abs() < 1e-6);
        assert_eq!(mismatches(&g, 0.75 * cell, sphere_sd(Vec3::ZERO, 1.0)), 0);
        let vol = g.occupied_count() as f32 * cell.powi(3);
        assert!(
            (vol / (4.0 / 3.0 * std::f32::consts::PI) - 1.0).abs() < 0.03,
            "{vol}"
        );
        let b = cube(Vec3::new(0.3, -0.2, 0.1), 0.5, false);
        let g = voxelize(&b, 20, 1, &job).unwrap();
        assert_eq!(
            mismatches(&g, 0.01, box_sd(Vec3::new(0.3, -0.2, 0.1), 0.5)),
            0
        );
        assert_eq!(g.occupied_count(), 20 * 20 * 20);
    }

    #[test]
    fn open_bottom_box_is_filled_away_from_its_hole() {
        let g = voxelize(&open_box(1.0), 32, 3, &Job::new()).unwrap();
        let sd = box_sd(Vec3::ZERO, 1.0);
        // Away from the hole plane z = -1 (where w passes 1/2), the open box
        // behaves like the closed one.
        let mut bad = 0;
        for z in 0..g.dims[2] {
            for y in 0..g.dims[1] {
                for x in 0..g.dims[0] {
                    let p = g.cell_center(x, y, z);
                    let d = sd(p);
                    let near_hole = (p.z + 1.0).abs() < 0.4 && p.x.abs() < 1.0 && p.y.abs() < 1.0;
                    if d.abs() > 0.75 * g.cell
                        && !near_hole
                        && (d < 0.0) != (g.occupied[g.index(x, y, z)] != 0)
                    {
                        bad += 1;
                    }
                }
            }
        }
        assert_eq!(bad, 0);
        // Plain ray parity upward would call the inside empty through the hole.
        let c = g.dims.map(|d| d / 2);
        assert_eq!(g.occupied[g.index(c[0], c[1], c[2])], 1);
    }

    #[test]
    fn interpenetrating_and_flipped_shells_give_the_union() {
        let (c1, c2) = (Vec3::new(-0.4, 0.0, 0.0), Vec3::new(0.4, 0.1, 0.0));
        let union = |p: Vec3| sphere_sd(c1, 0.7)(p).min(sphere_sd(c2, 0.6)(p));
        let job = Job::new();
        // Two interpenetrating outward spheres.
        let m = concat(&[uv_sphere(c1, 0.7, 64, 32), uv_sphere(c2, 0.6, 64, 32)]);
        let g = voxelize(&m, 40, 2, &job).unwrap();
        assert_eq!(mismatches(&g, 0.75 * g.cell, union), 0);
        // Same, second one inside-out: a plain signed sum would cancel it.
        let mut flipped = uv_sphere(c2, 0.6, 64, 32);
        for t in flipped.triangles.iter_mut() {
            t.swap(1, 2);
        }
        let m2 = concat(&[uv_sphere(c1, 0.7, 64, 32), flipped.clone()]);
        let g2 = voxelize(&m2, 40, 2, &job).unwrap();
        assert_eq!(g2, g);
        // A shell duplicated with flipped orientation (double-sided), with
        // its own vertices or sharing them: still the solid box.
        let h = 0.5;
        let dup = concat(&[cube(Vec3::ZERO, h, false), cube(Vec3::ZERO, h, true)]);
        let shared = {
            let a = cube(Vec3::ZERO, h, false);
            let b = cube(Vec3::ZERO, h, true);
            TriMesh {
                positions: a.positions.clone(),
                triangles: a.triangles.iter().chain(&b.triangles).copied().collect(),
            }
        };
        for m in [dup, shared] {
            let g = voxelize(&m, 16, 2, &job).unwrap();
            assert_eq!(mismatches(&g, 0.01, box_sd(Vec3::ZERO, h)), 0);
        }
    }

    #[test]
    fn sparse_evaluation_matches_cell_by_cell_exact_evaluation() {
        let m = concat(&[
            uv_sphere(Vec3::ZERO, 1.0, 24, 12),
            open_box(0.7),
            cube(Vec3::new(0.9, 0.3, 0.2), 0.45, true),
        ]);
        let g = voxelize(&m, 28, 2, &Job::new()).unwrap();
        let w = WindingNumber::build(&m).unwrap();
        let mut disagree = 0;
        for z in 0..g.dims[2] {
            for y in 0..g.dims[1] {
                for x in 0..g.dims[0] {
                    let s = inside_score_exact(&w, g.cell_center(x, y, z));
                    if (s - 0.5).abs() > 0.02 && (s >= 0.5) != (g.occupied[g.index(x, y, z)] != 0) {
                        disagree += 1;
                    }
                }
            }
        }
        assert_eq!(disagree, 0);
    }

    #[test]
    fn deterministic_across_threads_cancellable_and_validated() {
        let m = concat(&[uv_sphere(Vec3::ZERO, 1.0, 32, 16), open_box(0.8)]);
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| voxelize(&m, 40, 1, &Job::new()).unwrap())
        };
        assert_eq!(run(1), run(2));
        let job = Job::new();
        job.cancel();
        assert_eq!(voxelize(&m, 40, 1, &job), Err(Error::Cancelled));
        assert!(voxelize(&m, 0, 1, &Job::new()).is_err());
        let point = TriMesh::new(vec![Vec3::ONE; 3], vec![[0, 1, 2]]).unwrap();
        assert!(voxelize(&point, 8, 0, &Job::new()).is_err());
    }
}
