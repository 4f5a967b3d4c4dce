//! Drawing decomposition (paper 003, Sec. 4): each drawing of the model
//! sheet is split into a view-dependent line layer, a view-independent flat
//! colour layer over one global palette, and the user's fine-detail decals.
//!
//! 1. Lines: the [`LinesProvider`]'s map, thresholded at 0.5 and cleaned by
//!    morphology (closing, speck removal) as the paper's post-process, and
//!    restricted to the character's mask.
//! 2. Palette (Eq. 1): the "dominant colours of all drawings" are the flat
//!    pixels (inside the mask, off lines and decals, within `flat_delta_e`
//!    of their four neighbours) of every view, quantised in CIELAB into cubes
//!    of `quantise_delta_e`; the unique cubes, weighted by pixel count, are
//!    clustered by HDBSCAN (`crate::graph::hdbscan`), then small nearby
//!    clusters are merged iteratively until no pair qualifies. A palette
//!    colour is the weighted mean CIELAB of its member pixels (not a medoid:
//!    with noise and the quantisation the mean is the better estimate of the
//!    flat colour), converted to sRGB. HDBSCAN's noise cubes join the nearest
//!    cluster only when coverage is measured; they do not move its colour
//!    (noise cubes are mostly antialiasing mixtures).
//! 3. Labels (Eq. 2): per drawing, Potts alpha-expansion
//!    (`crate::graph::alpha_expansion`) on the 4-neighbour grid inside the
//!    mask, unary = CIELAB delta E to each palette colour (capped), flat
//!    unary on line and decal pixels so their labels come from the
//!    surrounding regions ("all pixels, including removed sketch lines"),
//!    up to a tie-break far below one Potts edge that puts a boundary under
//!    a stroke on the stroke's medial axis.
//!    Then `I_col(p) = c_{Y(p)}` (Eq. 3).
//! 4. Decals: the dominant label inside each decal mask is its background;
//!    the raw drawing's pixels farther than `decal_delta_e` from that colour
//!    are kept (chroma key).
//!
//! Graph-cut restriction (performance): a full-image alpha-expansion at
//! 1024x1024 is ~1M nodes per move and L moves per cycle. Pixels whose
//! label is certain — ordinary pixels whose whole `(2 band_radius + 1)^2`
//! window is ordinary, inside the mask and shares one cheapest label that
//! fits within `palette_tolerance_delta_e` — are fixed to that label; the
//! others (the band under lines and decals and around label boundaries) are
//! solved, one 4-connected component at a time, with the Potts terms to
//! fixed neighbours folded into their unaries, over the labels that occur in
//! or around the component. This is exact for the energy restricted to the
//! band, and the fixed interior is what the full solve gives there in
//! practice (its unaries dominate). Components run in parallel; each is a
//! pure function of its input, so results do not depend on threads.

use std::collections::{BTreeSet, HashMap};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::types::{DecalLayer, DecalMask, DecomposedView, Decomposition, SheetView, BACKGROUND};
use crate::error::{Error, Result};
use crate::graph::{alpha_expansion, hdbscan, HdbscanConfig, PottsEdge};
use crate::image::{
    delta_e76, distance_transform, label_components, lab_to_srgb, srgb_to_lab, Connectivity,
    Image, Mask,
};
use crate::job::Job;
use crate::provider::dark_strokes::clean_line_mask;
use crate::provider::LinesProvider;

/// The provider contract's line threshold (`crate::provider::LinesProvider`).
const LINE_THRESHOLD: f32 = 0.5;
/// Tie-break unary per pixel of distance on line and decal pixels (see
/// `label_view`), and the distance it saturates at.
const TIE_BREAK_PER_PX: f32 = 0.05;
const TIE_BREAK_CAP_PX: f32 = 20.0;

/// Settings of the decomposition. The paper gives no numbers for Sec. 4
/// (they live in its unavailable supplement); every default below is this
/// crate's choice, with the reason.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DecomposeConfig {
    /// Closing radius of the line post-process. Default 1 px (bridges
    /// one-pixel gaps without merging parallel strokes).
    pub line_close_radius: usize,
    /// Line components smaller than this are dropped. Default 8 px.
    pub line_min_speck_px: usize,
    /// A pixel is flat (a palette candidate) when its four neighbours are
    /// within this delta E. Default 8: mild scan noise and paper texture
    /// differ by 2-5, an antialiased edge between fills by 15 or more.
    pub flat_delta_e: f32,
    /// Edge of the CIELAB cubes colours are quantised into before
    /// clustering. Default 2 (about one just-noticeable difference).
    pub quantise_delta_e: f32,
    /// At most this many cubes (the heaviest) go into HDBSCAN, which is
    /// O(n^2); lighter cubes count as noise. Default 3000 (~0.1 s).
    pub max_cluster_cubes: usize,
    /// HDBSCAN `min_cluster_size` as a fraction of all flat pixels.
    /// Default 0.002 (a region of 0.2 % of the drawn area, ~500 px of three
    /// 512^2 views, is a colour of its own).
    pub min_cluster_fraction: f64,
    /// Lower bound of `min_cluster_size` in pixels. Default 16.
    pub min_cluster_px: usize,
    /// Two clusters closer than this delta E are merged when one of them is
    /// small. Default 12 (shadow and base tones of a palette differ by more;
    /// a noise-split colour by less).
    pub merge_delta_e: f32,
    /// A cluster is small below this fraction of all flat pixels. Default
    /// 0.02.
    pub small_cluster_fraction: f64,
    /// Clusters closer than this delta E are merged whatever their size:
    /// the labelling could not tell them apart. Default 5.
    pub distinct_delta_e: f32,
    /// More palette colours than this means the drawings are not flat
    /// coloured (a photo, a painted gradient): an input error. Default 32
    /// (model sheets use 5-20).
    pub max_palette_colours: usize,
    /// A flat pixel is explained by the palette when its colour is within
    /// this delta E of its cluster's colour; also the largest unary a pixel
    /// may have to be fixed outside the graph-cut band. Default 10.
    pub palette_tolerance_delta_e: f32,
    /// Fraction of flat pixels the palette must explain. Default 0.8.
    pub min_palette_coverage: f64,
    /// Fraction of the ordinary (mask, non-line, non-decal) pixels that must
    /// be flat. Default 0.3: flat fills are most of a model sheet's area,
    /// while a photo or noisy painting has almost no flat pixels.
    pub min_flat_fraction: f64,
    /// Unaries are `min(delta E, unary_cap_delta_e)`, so an outlier pixel
    /// (a stray mark) costs no more than a few boundary edges. Default 40.
    pub unary_cap_delta_e: f32,
    /// Potts weight per 4-neighbour edge with different labels, in delta E
    /// units. Default 8: a one-pixel bump of a boundary costs 2 edges = 16,
    /// more than the colour cost of an antialiased edge pixel.
    pub potts_weight: f64,
    /// Half-size of the window that must agree for a pixel to be fixed
    /// outside the graph-cut band. Default 2 px.
    pub band_radius: usize,
    /// Alpha-expansion cycles at most. Default 5 (it converges in 2-3).
    pub max_cycles: usize,
    /// A pixel of a decal mask is a decal pixel when its raw colour differs
    /// from the decal's background palette colour by more than this delta E.
    /// Default 15 (well above noise, below any visible mark).
    pub decal_delta_e: f32,
}

impl Default for DecomposeConfig {
    fn default() -> Self {
        Self {
            line_close_radius: 1,
            line_min_speck_px: 8,
            flat_delta_e: 8.0,
            quantise_delta_e: 2.0,
            max_cluster_cubes: 3000,
            min_cluster_fraction: 0.002,
            min_cluster_px: 16,
            merge_delta_e: 12.0,
            small_cluster_fraction: 0.02,
            distinct_delta_e: 5.0,
            max_palette_colours: 32,
            palette_tolerance_delta_e: 10.0,
            min_palette_coverage: 0.8,
            min_flat_fraction: 0.3,
            unary_cap_delta_e: 40.0,
            potts_weight: 8.0,
            band_radius: 2,
            max_cycles: 5,
            decal_delta_e: 15.0,
        }
    }
}

impl DecomposeConfig {
    fn validate(&self) -> Result<()> {
        let pos = |v: f64, name: &str| -> Result<()> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::input(format!(
                    "decompose config: {name} must be a finite number > 0, got {v}"
                )))
            }
        };
        pos(self.flat_delta_e as f64, "flat_delta_e")?;
        pos(self.quantise_delta_e as f64, "quantise_delta_e")?;
        pos(self.merge_delta_e as f64, "merge_delta_e")?;
        pos(self.distinct_delta_e as f64, "distinct_delta_e")?;
        pos(self.palette_tolerance_delta_e as f64, "palette_tolerance_delta_e")?;
        pos(self.unary_cap_delta_e as f64, "unary_cap_delta_e")?;
        pos(self.potts_weight, "potts_weight")?;
        pos(self.decal_delta_e as f64, "decal_delta_e")?;
        for (v, name) in [
            (self.min_cluster_fraction, "min_cluster_fraction"),
            (self.small_cluster_fraction, "small_cluster_fraction"),
            (self.min_palette_coverage, "min_palette_coverage"),
            (self.min_flat_fraction, "min_flat_fraction"),
        ] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(Error::input(format!(
                    "decompose config: {name} must lie in [0, 1], got {v}"
                )));
            }
        }
        if self.max_cluster_cubes < 2 || self.max_palette_colours == 0 || self.max_cycles == 0 {
            return Err(Error::input(
                "decompose config: max_cluster_cubes must be >= 2, max_palette_colours and max_cycles >= 1",
            ));
        }
        if self.min_cluster_px < 2 {
            return Err(Error::input(
                "decompose config: min_cluster_px must be at least 2 (HDBSCAN's smallest cluster)",
            ));
        }
        if self.line_close_radius > 64 || self.band_radius > 64 {
            return Err(Error::input(
                "decompose config: line_close_radius and band_radius must be at most 64 px",
            ));
        }
        Ok(())
    }
}

/// What the decomposition did, for the run report.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DecomposeLog {
    /// The line provider's name.
    pub lines_provider: String,
    /// Line pixels inside the mask, per view.
    pub line_pixels: Vec<usize>,
    /// Flat pixels over all views (the palette's sample).
    pub flat_pixels: usize,
    /// Flat pixels / ordinary pixels.
    pub flat_fraction: f64,
    /// Unique quantised colours, and how many went into HDBSCAN.
    pub unique_colours: usize,
    pub clustered_colours: usize,
    /// HDBSCAN's `min_cluster_size` (pixels) and cluster count.
    pub min_cluster_size: usize,
    pub hdbscan_clusters: usize,
    /// Merges of small nearby clusters.
    pub merges: usize,
    /// Fraction of flat pixels within tolerance of their palette colour.
    pub palette_coverage: f64,
    /// Pixels solved by the graph cut (not fixed), per view.
    pub band_pixels: Vec<usize>,
    /// Final Potts energy per view (sum over its components).
    pub label_energy: Vec<f64>,
    /// Kept pixels per decal.
    pub decal_pixels: Vec<usize>,
    /// Wall-clock seconds of the stages.
    pub seconds_lines: f64,
    pub seconds_palette: f64,
    pub seconds_labels: f64,
    pub seconds_decals: f64,
}

fn same_yaw(a: f64, b: f64) -> bool {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d) < 1e-6
}

/// Checks the drawings and decal masks before any work: at least one view;
/// every drawing the size of the first and holding finite sRGB values in
/// [0, 1]; each mask the size of its drawing with values 0/1 and at least
/// one set pixel; finite, pairwise distinct yaw angles (mod 360); each decal
/// mask naming an existing view, of that view's size, and overlapping the
/// character's mask.
pub fn validate_views(views: &[SheetView], decals: &[DecalMask]) -> Result<()> {
    let first = views.first().ok_or_else(|| {
        Error::input("model-sheet decomposition needs at least one drawing; got none")
    })?;
    let (w, h) = (first.image.width, first.image.height);
    for (k, v) in views.iter().enumerate() {
        let img = &v.image;
        if img.width != w || img.height != h {
            return Err(Error::input(format!(
                "drawing {k} is {}x{} pixels but drawing 0 is {w}x{h}; give all drawings of a sheet the same size",
                img.width, img.height
            )));
        }
        if w == 0 || h == 0 || img.data.len() != w * h {
            return Err(Error::input(format!(
                "drawing {k} of {w}x{h} pixels holds {} pixels",
                img.data.len()
            )));
        }
        if let Some(i) = img
            .data
            .iter()
            .position(|p| p[..3].iter().any(|c| !c.is_finite() || !(0.0..=1.0).contains(c)))
        {
            return Err(Error::input(format!(
                "drawing {k} pixel ({}, {}) has colour {:?}; colours must be finite sRGB values in [0, 1]",
                i % w,
                i / w,
                &img.data[i][..3]
            )));
        }
        let m = &v.mask;
        if m.width != w || m.height != h || m.data.len() != w * h {
            return Err(Error::input(format!(
                "mask of drawing {k} is {}x{} pixels ({} values) but the drawing is {w}x{h}",
                m.width,
                m.height,
                m.data.len()
            )));
        }
        if m.data.iter().any(|&x| x > 1) {
            return Err(Error::input(format!(
                "mask of drawing {k} holds values other than 0 and 1"
            )));
        }
        if m.count() == 0 {
            return Err(Error::input(format!(
                "mask of drawing {k} is empty; the mask must cover the character"
            )));
        }
        if !v.yaw_deg.is_finite() {
            return Err(Error::input(format!(
                "drawing {k} has a non-finite yaw {}",
                v.yaw_deg
            )));
        }
        if let Some(j) = views[..k].iter().position(|o| same_yaw(o.yaw_deg, v.yaw_deg)) {
            return Err(Error::input(format!(
                "drawings {j} and {k} have the same yaw ({} and {} degrees); each drawing must show a different view",
                views[j].yaw_deg, v.yaw_deg
            )));
        }
    }
    for (d, decal) in decals.iter().enumerate() {
        let view = views.get(decal.view).ok_or_else(|| {
            Error::input(format!(
                "decal mask {d} refers to drawing {}, but there are only {} drawings",
                decal.view,
                views.len()
            ))
        })?;
        let m = &decal.mask;
        if m.width != w || m.height != h || m.data.len() != w * h {
            return Err(Error::input(format!(
                "decal mask {d} is {}x{} pixels but drawing {} is {w}x{h}",
                m.width, m.height, decal.view
            )));
        }
        let inside = m
            .data
            .iter()
            .zip(&view.mask.data)
            .filter(|(&a, &b)| a != 0 && b != 0)
            .count();
        if inside == 0 {
            return Err(Error::input(format!(
                "decal mask {d} has no pixel inside the character's mask of drawing {}; draw it over the decal",
                decal.view
            )));
        }
    }
    Ok(())
}

/// The provider's line map of one view, validated, thresholded, cleaned and
/// restricted to the mask.
fn line_layer(
    view: &SheetView,
    k: usize,
    lines: &dyn LinesProvider,
    cfg: &DecomposeConfig,
) -> Result<Mask> {
    let (w, h) = (view.image.width, view.image.height);
    let map = lines.lines(&view.image)?;
    if map.len() != w * h {
        return Err(Error::Provider(format!(
            "line provider '{}' returned {} values for drawing {k} of {w}x{h} pixels",
            lines.name(),
            map.len()
        )));
    }
    if let Some(i) = map.iter().position(|v| !(v.is_finite() && (0.0..=1.0).contains(v))) {
        return Err(Error::Provider(format!(
            "line provider '{}' returned {} at pixel ({}, {}) of drawing {k}; values must lie in [0, 1]",
            lines.name(),
            map[i],
            i % w,
            i / w
        )));
    }
    let raw = Mask::new(w, h, map.iter().map(|&v| (v > LINE_THRESHOLD) as u8).collect())?;
    let clean = clean_line_mask(&raw, cfg.line_close_radius, cfg.line_min_speck_px)?;
    let data = clean
        .data
        .iter()
        .zip(&view.mask.data)
        .map(|(&l, &m)| l & m)
        .collect();
    Mask::new(w, h, data)
}

/// Per-pixel roles of one view.
struct ViewPixels {
    lab: Vec<[f32; 3]>,
    /// Inside the mask, off lines and decals: its colour is evidence.
    ordinary: Vec<bool>,
    /// Ordinary and within `flat_delta_e` of its four neighbours.
    flat: Vec<bool>,
}

fn view_pixels(view: &SheetView, lines: &Mask, decal_union: &[bool], cfg: &DecomposeConfig) -> ViewPixels {
    let (w, h) = (view.image.width, view.image.height);
    let lab: Vec<[f32; 3]> = view
        .image
        .data
        .par_iter()
        .map(|p| srgb_to_lab([p[0], p[1], p[2]]))
        .collect();
    let ordinary: Vec<bool> = (0..w * h)
        .map(|i| view.mask.data[i] != 0 && lines.data[i] == 0 && !decal_union[i])
        .collect();
    let flat: Vec<bool> = (0..w * h)
        .into_par_iter()
        .with_min_len(4096)
        .map(|i| {
            if !ordinary[i] {
                return false;
            }
            let (x, y) = (i % w, i / w);
            let near = |j: usize| ordinary[j] && delta_e76(lab[i], lab[j]) <= cfg.flat_delta_e;
            x > 0 && x + 1 < w && y > 0 && y + 1 < h
                && near(i - 1)
                && near(i + 1)
                && near(i - w)
                && near(i + w)
        })
        .collect();
    ViewPixels { lab, ordinary, flat }
}

/// One quantised colour: the sum of its pixels' CIELAB and their count.
#[derive(Clone, Copy)]
struct Cube {
    sum: [f64; 3],
    count: u64,
}

impl Cube {
    fn mean(&self) -> [f32; 3] {
        let n = self.count.max(1) as f64;
        [
            (self.sum[0] / n) as f32,
            (self.sum[1] / n) as f32,
            (self.sum[2] / n) as f32,
        ]
    }
}

struct Palette {
    lab: Vec<[f32; 3]>,
    srgb: Vec<[f32; 3]>,
}

/// Eq. 1: the global palette from the flat pixels of all views.
fn global_palette(pixels: &[ViewPixels], cfg: &DecomposeConfig, log: &mut DecomposeLog, job: &Job) -> Result<Palette> {
    let ordinary: usize = pixels.iter().map(|p| p.ordinary.iter().filter(|&&o| o).count()).sum();
    let flat: usize = pixels.iter().map(|p| p.flat.iter().filter(|&&f| f).count()).sum();
    log.flat_pixels = flat;
    log.flat_fraction = if ordinary == 0 { 0.0 } else { flat as f64 / ordinary as f64 };
    if ordinary == 0 {
        return Err(Error::input(
            "every pixel inside the masks is a line or a decal; nothing is left to take the palette from (check the masks and the line provider)",
        ));
    }
    if log.flat_fraction < cfg.min_flat_fraction {
        return Err(Error::input(format!(
            "the drawings have no flat colour regions: only {:.1} % of the character's pixels match their neighbours within delta E {} (need {:.0} %); the model-sheet method needs flat-coloured drawings, not photos or painted shading",
            100.0 * log.flat_fraction,
            cfg.flat_delta_e,
            100.0 * cfg.min_flat_fraction
        )));
    }
    // Quantise. Keys are integer cube coordinates; the map is read back in
    // sorted key order, so nothing depends on hashing.
    let q = cfg.quantise_delta_e as f64;
    let key = |c: [f32; 3]| -> (i32, i32, i32) {
        (
            (c[0] as f64 / q).floor() as i32,
            (c[1] as f64 / q).floor() as i32,
            (c[2] as f64 / q).floor() as i32,
        )
    };
    let mut map: HashMap<(i32, i32, i32), Cube> = HashMap::new();
    for p in pixels {
        for (c, _) in p.lab.iter().zip(&p.flat).filter(|(_, &f)| f) {
            let e = map.entry(key(*c)).or_insert(Cube {
                sum: [0.0; 3],
                count: 0,
            });
            for i in 0..3 {
                e.sum[i] += c[i] as f64;
            }
            e.count += 1;
        }
    }
    job.checkpoint()?;
    let mut cubes: Vec<((i32, i32, i32), Cube)> = map.into_iter().collect();
    // Heaviest first, ties by key: a total order.
    cubes.sort_by(|a, b| b.1.count.cmp(&a.1.count).then(a.0.cmp(&b.0)));
    log.unique_colours = cubes.len();
    let clustered = cubes.len().min(cfg.max_cluster_cubes);
    log.clustered_colours = clustered;
    let total = flat as f64;
    let min_cluster_size = ((cfg.min_cluster_fraction * total).ceil() as usize).max(cfg.min_cluster_px);
    log.min_cluster_size = min_cluster_size;
    if flat < min_cluster_size {
        return Err(Error::input(format!(
            "only {flat} flat pixels in all drawings, fewer than the smallest colour region ({min_cluster_size} px); give larger drawings or masks"
        )));
    }
    let points: Vec<f64> = cubes[..clustered]
        .iter()
        .flat_map(|(_, c)| c.mean().map(|v| v as f64))
        .collect();
    let weights: Vec<u32> = cubes[..clustered]
        .iter()
        .map(|(_, c)| u32::try_from(c.count).unwrap_or(u32::MAX))
        .collect();
    let labels = hdbscan(
        &points,
        3,
        Some(&weights),
        &HdbscanConfig {
            min_cluster_size,
            min_samples: None,
        },
    )?;
    job.checkpoint()?;
    let mut clusters: Vec<Cube> = Vec::new();
    for ((_, c), &l) in cubes.iter().zip(&labels) {
        if l >= 0 {
            let l = l as usize;
            if clusters.len() <= l {
                clusters.resize(
                    l + 1,
                    Cube {
                        sum: [0.0; 3],
                        count: 0,
                    },
                );
            }
            for i in 0..3 {
                clusters[l].sum[i] += c.sum[i];
            }
            clusters[l].count += c.count;
        }
    }
    clusters.retain(|c| c.count > 0);
    log.hdbscan_clusters = clusters.len();
    if clusters.is_empty() {
        // HDBSCAN never selects the root (allow_single_cluster = false), so a
        // one-colour sheet gives no cluster: its one colour is the cubes
        // within tolerance of the heaviest cube. The coverage test below
        // still rejects drawings that are not flat.
        let top = cubes[0].1.mean();
        let mut one = Cube {
            sum: [0.0; 3],
            count: 0,
        };
        for (_, c) in cubes.iter().filter(|(_, c)| delta_e76(c.mean(), top) <= cfg.palette_tolerance_delta_e) {
            for i in 0..3 {
                one.sum[i] += c.sum[i];
            }
            one.count += c.count;
        }
        clusters.push(one);
    }
    // Iterative merging of small nearby clusters (and of indistinguishable
    // ones), closest pair first, until no pair qualifies.
    let small = cfg.small_cluster_fraction * total;
    loop {
        let means: Vec<[f32; 3]> = clusters.iter().map(Cube::mean).collect();
        let mut best: Option<(f32, usize, usize)> = None;
        for i in 0..clusters.len() {
            for j in i + 1..clusters.len() {
                let d = delta_e76(means[i], means[j]);
                let smaller = clusters[i].count.min(clusters[j].count) as f64;
                let qualifies = d < cfg.distinct_delta_e || (d < cfg.merge_delta_e && smaller < small);
                if qualifies && best.is_none_or(|(bd, _, _)| d < bd) {
                    best = Some((d, i, j));
                }
            }
        }
        let Some((_, i, j)) = best else { break };
        let cj = clusters.remove(j);
        for c in 0..3 {
            clusters[i].sum[c] += cj.sum[c];
        }
        clusters[i].count += cj.count;
        log.merges += 1;
    }
    clusters.sort_by(|a, b| {
        b.count
            .cmp(&a.count)
            .then_with(|| a.mean().partial_cmp(&b.mean()).unwrap_or(std::cmp::Ordering::Equal))
    });
    if clusters.len() > cfg.max_palette_colours {
        return Err(Error::input(format!(
            "the drawings need {} palette colours, more than max_palette_colours = {}; they do not look flat coloured (a photo or painted gradient?). Use flat-coloured drawings or raise max_palette_colours",
            clusters.len(),
            cfg.max_palette_colours
        )));
    }
    let lab: Vec<[f32; 3]> = clusters.iter().map(Cube::mean).collect();
    // Coverage: every flat cube (clustered or not) against its nearest
    // palette colour.
    let explained: u64 = cubes
        .iter()
        .filter(|(_, c)| {
            let m = c.mean();
            lab.iter().any(|&p| delta_e76(m, p) <= cfg.palette_tolerance_delta_e)
        })
        .map(|(_, c)| c.count)
        .sum();
    log.palette_coverage = explained as f64 / total;
    if log.palette_coverage < cfg.min_palette_coverage {
        return Err(Error::input(format!(
            "the {}-colour palette explains only {:.1} % of the flat pixels within delta E {} (need {:.0} %): the drawings have no flat colour regions (smooth gradients or photographic shading); use flat-coloured drawings",
            lab.len(),
            100.0 * log.palette_coverage,
            cfg.palette_tolerance_delta_e,
            100.0 * cfg.min_palette_coverage
        )));
    }
    let srgb = lab.iter().map(|&c| lab_to_srgb(c).map(|v| v.clamp(0.0, 1.0))).collect();
    Ok(Palette { lab, srgb })
}

/// Labels of one view (Eq. 2) and the number of band pixels and the energy.
fn label_view(
    view: &SheetView,
    px: &ViewPixels,
    palette: &Palette,
    cfg: &DecomposeConfig,
    job: &Job,
) -> Result<(Vec<u32>, usize, f64)> {
    let (w, h) = (view.image.width, view.image.height);
    let n = w * h;
    let l = palette.lab.len();
    let inside = |i: usize| view.mask.data[i] != 0;
    // Cheapest label of ordinary pixels; others take their nearest ordinary
    // pixel's (the alpha-expansion's start, and a fill for unreachable ones).
    let cheapest: Vec<(u32, f32)> = (0..n)
        .into_par_iter()
        .with_min_len(4096)
        .map(|i| {
            if !px.ordinary[i] {
                return (BACKGROUND, f32::INFINITY);
            }
            let mut best = (0u32, f32::INFINITY);
            for (k, &c) in palette.lab.iter().enumerate() {
                let d = delta_e76(px.lab[i], c);
                if d < best.1 {
                    best = (k as u32, d);
                }
            }
            best
        })
        .collect();
    let ord_mask = Mask::new(w, h, px.ordinary.iter().map(|&o| o as u8).collect())?;
    let nearest = distance_transform(&ord_mask).nearest;
    let init: Vec<u32> = (0..n)
        .map(|i| {
            if !inside(i) {
                BACKGROUND
            } else if px.ordinary[i] {
                cheapest[i].0
            } else {
                // A mask with no ordinary pixel at all gets label 0 (nothing
                // else is known about it).
                nearest
                    .get(i)
                    .and_then(|&j| cheapest.get(j as usize))
                    .map(|c| c.0)
                    .filter(|&c| c != BACKGROUND)
                    .unwrap_or(0)
            }
        })
        .collect();
    // Fixed pixels: the whole window ordinary, inside, with one cheapest
    // label that fits.
    let r = cfg.band_radius as isize;
    let fixed: Vec<bool> = (0..n)
        .into_par_iter()
        .with_min_len(4096)
        .map(|i| {
            if !px.ordinary[i] || cheapest[i].1 > cfg.palette_tolerance_delta_e {
                return false;
            }
            let (x, y) = ((i % w) as isize, (i / w) as isize);
            let lab = cheapest[i].0;
            for dy in -r..=r {
                for dx in -r..=r {
                    let (xx, yy) = (x + dx, y + dy);
                    if xx < 0 || yy < 0 || xx >= w as isize || yy >= h as isize {
                        return false;
                    }
                    let j = xx as usize + w * yy as usize;
                    if !px.ordinary[j] || cheapest[j].0 != lab {
                        return false;
                    }
                }
            }
            true
        })
        .collect();
    // Tie-break on line and decal pixels: their unary is flat up to
    // `TIE_BREAK_PER_PX` times the distance to the nearest fixed pixel of the
    // label (capped). Every cut through a stroke of a given length costs the
    // same Potts energy, so without it the boundary could sit anywhere across
    // the stroke; with it, it sits on the stroke's medial axis, where the
    // drawn boundary is. The term is at most `TIE_BREAK_CAP_PX *
    // TIE_BREAK_PER_PX` = 1, far below one Potts edge, so it never decides
    // anything but ties.
    let needs_tie_break = (0..n).any(|i| inside(i) && !px.ordinary[i]);
    let tie_break: Vec<Vec<f32>> = if needs_tie_break {
        (0..l)
            .into_par_iter()
            .map(|k| {
                let seeds: Vec<u8> = (0..n).map(|i| (fixed[i] && cheapest[i].0 == k as u32) as u8).collect();
                let dist = Mask::new(w, h, seeds).map(|m| distance_transform(&m).distance);
                dist.map(|d| d.into_iter().map(|v| v.min(TIE_BREAK_CAP_PX)).collect())
            })
            .collect::<Result<Vec<_>>>()?
    } else {
        Vec::new()
    };
    let unary_of = |i: usize, k: usize| -> f64 {
        if px.ordinary[i] {
            delta_e76(px.lab[i], palette.lab[k]).min(cfg.unary_cap_delta_e) as f64
        } else {
            tie_break
                .get(k)
                .and_then(|d| d.get(i))
                .map_or(0.0, |&d| (TIE_BREAK_PER_PX * d) as f64)
        }
    };
    let band = Mask::new(w, h, (0..n).map(|i| (inside(i) && !fixed[i]) as u8).collect())?;
    let band_count = band.count();
    let comps = label_components(&band, Connectivity::Four);
    let mut members: Vec<Vec<u32>> = vec![Vec::new(); comps.count];
    for (i, &c) in comps.labels.iter().enumerate() {
        if c != 0 {
            members[c as usize - 1].push(i as u32);
        }
    }
    let solved: Vec<Result<(Vec<u32>, f64)>> = members
        .par_iter()
        .map(|nodes| {
            job.checkpoint()?;
            solve_component(nodes, w, h, l, &init, &fixed, &inside, &unary_of, cfg, job)
        })
        .collect();
    let mut labels = init;
    let mut energy = 0.0;
    for (nodes, s) in members.iter().zip(solved) {
        let (local, e) = s?;
        energy += e;
        for (&i, &lab) in nodes.iter().zip(&local) {
            labels[i as usize] = lab;
        }
    }
    Ok((labels, band_count, energy))
}

/// Alpha-expansion over one band component; Potts terms to fixed
/// neighbours are folded into the unaries. Returns the component's labels
/// (in `nodes` order) and its energy.
#[allow(clippy::too_many_arguments)]
fn solve_component(
    nodes: &[u32],
    w: usize,
    h: usize,
    label_count: usize,
    init: &[u32],
    fixed: &[bool],
    inside: &(dyn Fn(usize) -> bool + Sync),
    unary_of: &(dyn Fn(usize, usize) -> f64 + Sync),
    cfg: &DecomposeConfig,
    job: &Job,
) -> Result<(Vec<u32>, f64)> {
    let neighbours = |i: usize| {
        let (x, y) = (i % w, i / w);
        [
            (x > 0).then(|| i - 1),
            (x + 1 < w).then(|| i + 1),
            (y > 0).then(|| i - w),
            (y + 1 < h).then(|| i + w),
        ]
        .into_iter()
        .flatten()
        .filter(|&j| inside(j))
    };
    // The labels that can matter: each node's start label and those of
    // fixed neighbours, plus each ordinary node's cheapest (its start).
    let mut used: BTreeSet<u32> = BTreeSet::new();
    for &i in nodes {
        let i = i as usize;
        used.insert(init[i]);
        for j in neighbours(i) {
            if fixed[j] {
                used.insert(init[j]);
            }
        }
    }
    used.retain(|&k| (k as usize) < label_count);
    let labels: Vec<u32> = used.into_iter().collect();
    if labels.is_empty() {
        return Err(Error::numerical("decompose: a band component has no candidate label"));
    }
    let m = labels.len();
    let local_of = |k: u32| labels.iter().position(|&x| x == k);
    let mut index: HashMap<u32, u32> = HashMap::with_capacity(nodes.len());
    for (a, &i) in nodes.iter().enumerate() {
        index.insert(i, a as u32);
    }
    let mut unary = vec![0.0f64; nodes.len() * m];
    let mut edges: Vec<PottsEdge> = Vec::new();
    let mut start = vec![0u32; nodes.len()];
    for (a, &i) in nodes.iter().enumerate() {
        let i = i as usize;
        let row = &mut unary[a * m..(a + 1) * m];
        for (s, &k) in labels.iter().enumerate() {
            row[s] = unary_of(i, k as usize);
        }
        for j in neighbours(i) {
            if fixed[j] {
                for (s, &k) in labels.iter().enumerate() {
                    if k != init[j] {
                        row[s] += cfg.potts_weight;
                    }
                }
            } else if j > i {
                if let Some(&b) = index.get(&(j as u32)) {
                    edges.push(PottsEdge {
                        a: a as u32,
                        b,
                        weight: cfg.potts_weight,
                    });
                }
            }
        }
        start[a] = local_of(init[i]).unwrap_or(0) as u32;
    }
    let res = if m == 1 {
        crate::graph::AlphaExpansion {
            energy: crate::graph::potts_energy(&unary, 1, &edges, &start),
            labels: start,
            history: Vec::new(),
            cycles: 0,
        }
    } else {
        alpha_expansion(&unary, m, &edges, Some(&start), cfg.max_cycles, job)?
    };
    let out = res
        .labels
        .iter()
        .map(|&s| labels.get(s as usize).copied().unwrap_or(0))
        .collect();
    Ok((out, res.energy))
}

/// Sec. 4 in full: line layers, the global palette (Eq. 1), per-view labels
/// (Eq. 2), flat colour layers (Eq. 3) and chroma-keyed decals. Inputs are
/// checked by [`validate_views`] first; a line map that breaks the provider
/// contract is an [`Error::Provider`]; drawings without flat colour regions
/// are an [`Error::Input`].
pub fn decompose(
    views: &[SheetView],
    decals: &[DecalMask],
    lines: &dyn LinesProvider,
    cfg: &DecomposeConfig,
    job: &Job,
) -> Result<(Decomposition, DecomposeLog)> {
    validate_views(views, decals)?;
    cfg.validate()?;
    let mut log = DecomposeLog {
        lines_provider: lines.name().to_string(),
        ..Default::default()
    };
    let (w, h) = (views[0].image.width, views[0].image.height);

    job.stage("decompose: lines");
    let t = Instant::now();
    let mut line_layers = Vec::with_capacity(views.len());
    for (k, v) in views.iter().enumerate() {
        job.step(k, views.len())?;
        line_layers.push(line_layer(v, k, lines, cfg)?);
    }
    log.line_pixels = line_layers.iter().map(Mask::count).collect();
    log.seconds_lines = t.elapsed().as_secs_f64();

    job.stage("decompose: palette");
    job.checkpoint()?;
    let t = Instant::now();
    let mut decal_union = vec![vec![false; w * h]; views.len()];
    for d in decals {
        if let Some(u) = decal_union.get_mut(d.view) {
            for (u, &m) in u.iter_mut().zip(&d.mask.data) {
                *u |= m != 0;
            }
        }
    }
    let pixels: Vec<ViewPixels> = views
        .iter()
        .zip(&line_layers)
        .zip(&decal_union)
        .map(|((v, l), d)| view_pixels(v, l, d, cfg))
        .collect();
    let palette = global_palette(&pixels, cfg, &mut log, job)?;
    log.seconds_palette = t.elapsed().as_secs_f64();

    job.stage("decompose: labels");
    let t = Instant::now();
    let labelled: Vec<Result<(Vec<u32>, usize, f64)>> = views
        .par_iter()
        .zip(pixels.par_iter())
        .map(|(v, p)| label_view(v, p, &palette, cfg, job))
        .collect();
    let mut out_views = Vec::with_capacity(views.len());
    for ((v, lines), res) in views.iter().zip(line_layers).zip(labelled) {
        let (labels, band, energy) = res?;
        log.band_pixels.push(band);
        log.label_energy.push(energy);
        let colour_px = labels
            .iter()
            .map(|&k| match palette.srgb.get(k as usize) {
                Some(c) => [c[0], c[1], c[2], 1.0],
                None => [0.0; 4],
            })
            .collect();
        let colour = Image::new(v.image.width, v.image.height, colour_px)?;
        out_views.push(DecomposedView {
            lines,
            labels,
            colour,
        });
    }
    log.seconds_labels = t.elapsed().as_secs_f64();

    job.stage("decompose: decals");
    job.checkpoint()?;
    let t = Instant::now();
    let mut layers = Vec::with_capacity(decals.len());
    for (d, decal) in decals.iter().enumerate() {
        job.step(d, decals.len())?;
        let (view, dv, px) = match (views.get(decal.view), out_views.get(decal.view), pixels.get(decal.view)) {
            (Some(a), Some(b), Some(c)) => (a, b, c),
            _ => return Err(Error::input(format!("decal mask {d} refers to a missing drawing"))),
        };
        let inside: Vec<usize> = (0..w * h)
            .filter(|&i| decal.mask.data[i] != 0 && view.mask.data[i] != 0)
            .collect();
        let mut votes = vec![0usize; palette.lab.len()];
        for &i in &inside {
            if let Some(v) = votes.get_mut(dv.labels[i] as usize) {
                *v += 1;
            }
        }
        // Most votes, ties to the smaller label.
        let background = (0..votes.len()).fold(0usize, |b, k| if votes[k] > votes[b] { k } else { b });
        let key = palette.lab[background];
        let kept: Vec<([u32; 2], [f32; 3])> = inside
            .iter()
            .filter(|&&i| delta_e76(px.lab[i], key) > cfg.decal_delta_e)
            .map(|&i| {
                let p = view.image.data[i];
                ([(i % w) as u32, (i / w) as u32], [p[0], p[1], p[2]])
            })
            .collect();
        log.decal_pixels.push(kept.len());
        layers.push(DecalLayer {
            view: decal.view,
            background_label: background as u32,
            pixels: kept,
        });
    }
    log.seconds_decals = t.elapsed().as_secs_f64();
    job.set_fraction(1.0);
    Ok((
        Decomposition {
            palette: palette.srgb,
            views: out_views,
            decals: layers,
        },
        log,
    ))
}
