//! Drawing decomposition (paper 003, Sec. 4): each drawing of the model
//! sheet is split into a view-dependent line layer, a view-independent flat
//! colour layer over one global palette, and the user's fine-detail decals.
//!
//! 1. Lines: the [`LinesProvider`]'s map, thresholded at 0.5 and cleaned by
//!    morphology (closing, speck removal) as the paper's post-process, and
//!    restricted to the character's mask. For the palette and the labels
//!    the lines are widened by `line_fringe_px` (their antialiased fringe);
//!    the returned line layer is not.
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
//!    mask, unary = CIELAB delta E to each palette colour (capped). Line and
//!    decal pixels have no colour evidence, so their labels come from the
//!    surrounding regions ("all pixels, including removed sketch lines"):
//!    their unary is not flat but grows with the distance to the nearest
//!    pixel of each label, which puts a boundary under a stroke on the
//!    stroke's medial axis (a flat unary lets Potts take the shortest cut,
//!    cutting the corners of round shapes and shrinking thin regions).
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
    delta_e76, dilate, distance_transform, lab_to_srgb, label_components, srgb_to_lab,
    Connectivity, Footprint, Image, Mask,
};
use crate::job::Job;
use crate::provider::dark_strokes::clean_line_mask;
use crate::provider::LinesProvider;

/// The provider contract's line threshold (`crate::provider::LinesProvider`).
const LINE_THRESHOLD: f32 = 0.5;

/// Settings of the decomposition. The paper gives no numbers for Sec. 4
/// (they live in its unavailable supplement); every default below is this
/// crate's choice, with the reason.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DecomposeConfig {
    /// Closing radius of the line post-process. Default 1 px (bridges
    /// one-pixel gaps without merging parallel strokes).
    pub line_close_radius: usize,
    /// Line components smaller than this are dropped. Default 8 px.
    pub line_min_speck_px: usize,
    /// The labelling treats pixels within this distance (square) of a line
    /// as removed too: a stroke's antialiased fringe mixes ink with the
    /// fill, and such a mixture can sit nearer a darker palette colour than
    /// the fill it belongs to (a strip of wrong label along every stroke).
    /// Default 1 px (antialiasing spreads an edge over about one pixel).
    pub line_fringe_px: usize,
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
    /// Unary of a removed (line, fringe or decal) pixel per pixel of
    /// distance to the nearest well-explained pixel of the label, in delta
    /// E. Default 0.5: strong enough that a boundary under a stroke follows
    /// the stroke's medial axis (where the drawn boundary is) instead of the
    /// shortest cut across it, which would cut the corners of round shapes
    /// and shrink thin regions (a Potts edge costs 8; shrinking a 60 px long
    /// strip by one row saves 2 edges but costs 60 pixels x 1).
    pub fill_distance_weight: f64,
    /// The distance above saturates here. Default 20 px.
    pub fill_distance_cap_px: f32,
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
            line_fringe_px: 1,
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
            fill_distance_weight: 0.5,
            fill_distance_cap_px: 20.0,
            max_cycles: 5,
            decal_delta_e: 15.0,
        }
    }
}

impl DecomposeConfig {
    pub(crate) fn validate(&self) -> Result<()> {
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
        pos(
            self.palette_tolerance_delta_e as f64,
            "palette_tolerance_delta_e",
        )?;
        pos(self.unary_cap_delta_e as f64, "unary_cap_delta_e")?;
        pos(self.potts_weight, "potts_weight")?;
        pos(self.decal_delta_e as f64, "decal_delta_e")?;
        pos(self.fill_distance_cap_px as f64, "fill_distance_cap_px")?;
        if !(self.fill_distance_weight.is_finite() && self.fill_distance_weight >= 0.0) {
            return Err(Error::input(format!(
                "decompose config: fill_distance_weight must be finite and >= 0, got {}",
                self.fill_distance_weight
            )));
        }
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
        if self.line_close_radius > 64 || self.band_radius > 64 || self.line_fringe_px > 64 {
            return Err(Error::input(
                "decompose config: line_close_radius, line_fringe_px and band_radius must be at most 64 px",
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
        if let Some(i) = img.data.iter().position(|p| {
            p[..3]
                .iter()
                .any(|c| !c.is_finite() || !(0.0..=1.0).contains(c))
        }) {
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
        if let Some(j) = views[..k]
            .iter()
            .position(|o| same_yaw(o.yaw_deg, v.yaw_deg))
        {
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
    if let Some(i) = map
        .iter()
        .position(|v| !(v.is_finite() && (0.0..=1.0).contains(v)))
    {
        return Err(Error::Provider(format!(
            "line provider '{}' returned {} at pixel ({}, {}) of drawing {k}; values must lie in [0, 1]",
            lines.name(),
            map[i],
            i % w,
            i / w
        )));
    }
    let raw = Mask::new(
        w,
        h,
        map.iter().map(|&v| (v > LINE_THRESHOLD) as u8).collect(),
    )?;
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
    /// Inside the mask, off lines (with their fringe) and decals: its colour
    /// is evidence.
    ordinary: Vec<bool>,
    /// Ordinary and within `flat_delta_e` of its four neighbours.
    flat: Vec<bool>,
}

fn view_pixels(
    view: &SheetView,
    lines: &Mask,
    decal_union: &[bool],
    cfg: &DecomposeConfig,
) -> ViewPixels {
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
            x > 0
                && x + 1 < w
                && y > 0
                && y + 1 < h
                && near(i - 1)
                && near(i + 1)
                && near(i - w)
                && near(i + w)
        })
        .collect();
    ViewPixels {
        lab,
        ordinary,
        flat,
    }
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
fn global_palette(
    pixels: &[ViewPixels],
    cfg: &DecomposeConfig,
    log: &mut DecomposeLog,
    job: &Job,
) -> Result<Palette> {
    let ordinary: usize = pixels
        .iter()
        .map(|p| p.ordinary.iter().filter(|&&o| o).count())
        .sum();
    let flat: usize = pixels
        .iter()
        .map(|p| p.flat.iter().filter(|&&f| f).count())
        .sum();
    log.flat_pixels = flat;
    log.flat_fraction = if ordinary == 0 {
        0.0
    } else {
        flat as f64 / ordinary as f64
    };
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
    let min_cluster_size =
        ((cfg.min_cluster_fraction * total).ceil() as usize).max(cfg.min_cluster_px);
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
        for (_, c) in cubes
            .iter()
            .filter(|(_, c)| delta_e76(c.mean(), top) <= cfg.palette_tolerance_delta_e)
        {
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
                let qualifies =
                    d < cfg.distinct_delta_e || (d < cfg.merge_delta_e && smaller < small);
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
        b.count.cmp(&a.count).then_with(|| {
            a.mean()
                .partial_cmp(&b.mean())
                .unwrap_or(std::cmp::Ordering::Equal)
        })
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
            lab.iter()
                .any(|&p| delta_e76(m, p) <= cfg.palette_tolerance_delta_e)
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
    let srgb = lab
        .iter()
        .map(|&c| lab_to_srgb(c).map(|v| v.clamp(0.0, 1.0)))
        .collect();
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
    // Removed (line, fringe, decal) pixels carry no colour evidence; their
    // unary is `fill_distance_weight` times the distance to the nearest
    // well-explained pixel of the label (capped), so labels are filled in
    // from the surroundings and a boundary under a stroke sits on the
    // stroke's medial axis (see `DecomposeConfig::fill_distance_weight`).
    let needs_fill = (0..n).any(|i| inside(i) && !px.ordinary[i]);
    let fill_distance: Vec<Vec<f32>> = if needs_fill {
        (0..l)
            .into_par_iter()
            .map(|k| {
                let seeds: Vec<u8> = (0..n)
                    .map(|i| {
                        (px.ordinary[i]
                            && cheapest[i].0 == k as u32
                            && cheapest[i].1 <= cfg.palette_tolerance_delta_e)
                            as u8
                    })
                    .collect();
                let dist = Mask::new(w, h, seeds).map(|m| distance_transform(&m).distance);
                dist.map(|d| {
                    d.into_iter()
                        .map(|v| v.min(cfg.fill_distance_cap_px))
                        .collect()
                })
            })
            .collect::<Result<Vec<_>>>()?
    } else {
        Vec::new()
    };
    let unary_of = |i: usize, k: usize| -> f64 {
        if px.ordinary[i] {
            delta_e76(px.lab[i], palette.lab[k]).min(cfg.unary_cap_delta_e) as f64
        } else {
            fill_distance
                .get(k)
                .and_then(|d| d.get(i))
                .map_or(0.0, |&d| cfg.fill_distance_weight * d as f64)
        }
    };
    let band = Mask::new(
        w,
        h,
        (0..n).map(|i| (inside(i) && !fixed[i]) as u8).collect(),
    )?;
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
        return Err(Error::numerical(
            "decompose: a band component has no candidate label",
        ));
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
    // Views in parallel (the provider is Sync); results in view order.
    let line_layers = views
        .par_iter()
        .enumerate()
        .map(|(k, v)| {
            job.checkpoint()?;
            line_layer(v, k, lines, cfg)
        })
        .collect::<Vec<Result<Mask>>>()
        .into_iter()
        .collect::<Result<Vec<Mask>>>()?;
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
    let mut pixels: Vec<ViewPixels> = Vec::with_capacity(views.len());
    for ((v, l), d) in views.iter().zip(&line_layers).zip(&decal_union) {
        let removed = if cfg.line_fringe_px > 0 {
            dilate(
                l,
                Footprint::Square {
                    width: 2 * cfg.line_fringe_px + 1,
                },
            )?
        } else {
            l.clone()
        };
        pixels.push(view_pixels(v, &removed, d, cfg));
    }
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
        let (view, dv, px) = match (
            views.get(decal.view),
            out_views.get(decal.view),
            pixels.get(decal.view),
        ) {
            (Some(a), Some(b), Some(c)) => (a, b, c),
            _ => {
                return Err(Error::input(format!(
                    "decal mask {d} refers to a missing drawing"
                )))
            }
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
        let background =
            (0..votes.len()).fold(0usize, |b, k| if votes[k] > votes[b] { k } else { b });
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::provider::dark_strokes::DarkStrokes;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The sheet's true palette (sRGB): body, head, legs, belt.
    const TRUTH: [[f32; 3]; 4] = [
        [0.85, 0.45, 0.30],
        [0.96, 0.82, 0.68],
        [0.25, 0.35, 0.75],
        [0.35, 0.65, 0.35],
    ];
    const INK: [f32; 3] = [0.08, 0.08, 0.08];
    const EYE: [f32; 3] = [0.12, 0.08, 0.06];

    #[derive(Clone, Copy)]
    enum Shape {
        Ellipse {
            cx: f32,
            cy: f32,
            rx: f32,
            ry: f32,
        },
        Rect {
            x0: f32,
            y0: f32,
            x1: f32,
            y1: f32,
        },
        /// The rows `y0..y1` of an ellipse (a belt drawn across the body).
        Band {
            y0: f32,
            y1: f32,
            cx: f32,
            cy: f32,
            rx: f32,
            ry: f32,
        },
    }

    impl Shape {
        /// Signed distance (approximate for ellipses), < 0 inside.
        fn sdf(&self, x: f32, y: f32) -> f32 {
            match *self {
                Shape::Ellipse { cx, cy, rx, ry } => {
                    let r = (((x - cx) / rx).powi(2) + ((y - cy) / ry).powi(2)).sqrt();
                    (r - 1.0) * rx.min(ry)
                }
                Shape::Rect { x0, y0, x1, y1 } => {
                    let dx = (x0 - x).max(x - x1);
                    let dy = (y0 - y).max(y - y1);
                    let out = (dx.max(0.0).powi(2) + dy.max(0.0).powi(2)).sqrt();
                    out + dx.max(dy).min(0.0)
                }
                Shape::Band {
                    y0,
                    y1,
                    cx,
                    cy,
                    rx,
                    ry,
                } => {
                    let body = Shape::Ellipse { cx, cy, rx, ry }.sdf(x, y);
                    body.max((y0 - y).max(y - y1))
                }
            }
        }
    }

    struct Truth {
        labels: Vec<u32>,
        lines: Vec<bool>,
        eyes: Vec<bool>,
    }

    /// Shapes of view `k` (0 front, 1 side, 2 back) at `n` px, back to front.
    fn shapes(n: usize, k: usize) -> (Vec<(Shape, u32)>, Vec<Shape>) {
        let s = n as f32 / 128.0;
        let e = |cx: f32, cy: f32, rx: f32, ry: f32| Shape::Ellipse {
            cx: cx * s,
            cy: cy * s,
            rx: rx * s,
            ry: ry * s,
        };
        let r = |x0: f32, y0: f32, x1: f32, y1: f32| Shape::Rect {
            x0: x0 * s,
            y0: y0 * s,
            x1: x1 * s,
            y1: y1 * s,
        };
        let rx = if k == 1 { 18.0 } else { 26.0 };
        let mut v = Vec::new();
        if k == 1 {
            v.push((r(56.0, 98.0, 72.0, 122.0), 2));
        } else {
            v.push((r(44.0, 98.0, 60.0, 122.0), 2));
            v.push((r(68.0, 98.0, 84.0, 122.0), 2));
        }
        v.push((e(64.0, 80.0, rx, 30.0), 0));
        v.push((
            Shape::Band {
                y0: 76.0 * s,
                y1: 84.0 * s,
                cx: 64.0 * s,
                cy: 80.0 * s,
                rx: rx * s,
                ry: 30.0 * s,
            },
            3,
        ));
        v.push((e(64.0, 34.0, 18.0, 18.0), 1));
        let eyes = if k == 0 {
            vec![e(57.0, 33.0, 3.5, 3.5), e(71.0, 33.0, 3.5, 3.5)]
        } else {
            Vec::new()
        };
        (v, eyes)
    }

    /// What a point of view `k` shows: (region, on a line, in an eye, min sdf).
    fn probe(
        shapes: &[(Shape, u32)],
        eyes: &[Shape],
        hw: f32,
        x: f32,
        y: f32,
    ) -> (Option<u32>, bool, bool, u32, f32) {
        let d: Vec<f32> = shapes.iter().map(|(s, _)| s.sdf(x, y)).collect();
        let top = (0..shapes.len())
            .rev()
            .find(|&i| d[i] < 0.0)
            .map(|i| shapes[i].1);
        let line = (0..shapes.len())
            .any(|i| d[i].abs() < hw && !(i + 1..shapes.len()).any(|j| d[j] < -hw));
        let eye = eyes.iter().any(|e| e.sdf(x, y) < 0.0);
        let (nearest, dmin) =
            (0..shapes.len()).fold(
                (0, f32::INFINITY),
                |b, i| if d[i] <= b.1 { (i, d[i]) } else { b },
            );
        (top, line, eye, shapes[nearest].1, dmin)
    }

    /// One antialiased (4x4 supersampled), mildly noisy drawing of view `k`
    /// with 2.5 px ink lines on the silhouette and between regions, and its
    /// truth.
    fn drawing(n: usize, k: usize, seed: u64) -> (SheetView, Truth) {
        let (sh, eyes) = shapes(n, k);
        let hw = 1.25 * n as f32 / 128.0;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut img = Vec::with_capacity(n * n);
        let mut mask = Vec::with_capacity(n * n);
        let mut t = Truth {
            labels: Vec::with_capacity(n * n),
            lines: Vec::with_capacity(n * n),
            eyes: Vec::with_capacity(n * n),
        };
        for y in 0..n {
            for x in 0..n {
                let mut acc = [0.0f32; 3];
                for sy in 0..4 {
                    for sx in 0..4 {
                        let (px, py) = (
                            x as f32 + (sx as f32 + 0.5) / 4.0,
                            y as f32 + (sy as f32 + 0.5) / 4.0,
                        );
                        let (top, line, eye, _, _) = probe(&sh, &eyes, hw, px, py);
                        let c = if line {
                            INK
                        } else if eye {
                            EYE
                        } else if let Some(l) = top {
                            TRUTH[l as usize]
                        } else {
                            [1.0, 1.0, 1.0]
                        };
                        for i in 0..3 {
                            acc[i] += c[i] / 16.0;
                        }
                    }
                }
                let noisy = acc.map(|c| (c + rng.random_range(-0.02f32..0.02)).clamp(0.0, 1.0));
                img.push([noisy[0], noisy[1], noisy[2], 1.0]);
                let (top, line, eye, nearest, dmin) =
                    probe(&sh, &eyes, hw, x as f32 + 0.5, y as f32 + 0.5);
                let inside = dmin < hw;
                mask.push(inside as u8);
                t.labels.push(if !inside {
                    BACKGROUND
                } else {
                    top.unwrap_or(nearest)
                });
                t.lines.push(inside && line);
                t.eyes.push(eye);
            }
        }
        (
            SheetView {
                image: Image::new(n, n, img).unwrap(),
                mask: Mask::new(n, n, mask).unwrap(),
                yaw_deg: [0.0, 90.0, 180.0][k],
            },
            t,
        )
    }

    fn sheet(n: usize) -> (Vec<SheetView>, Vec<Truth>, Vec<DecalMask>) {
        let (views, truths): (Vec<_>, Vec<_>) = (0..3).map(|k| drawing(n, k, 7 + k as u64)).unzip();
        let s = n as f32 / 128.0;
        let decal = (0..n * n)
            .map(|i| {
                let (x, y) = ((i % n) as f32 + 0.5, (i / n) as f32 + 0.5);
                (x > 50.0 * s && x < 78.0 * s && y > 27.0 * s && y < 40.0 * s) as u8
            })
            .collect();
        let decals = vec![DecalMask {
            view: 0,
            mask: Mask::new(n, n, decal).unwrap(),
        }];
        (views, truths, decals)
    }

    /// Palette index -> truth index by nearest colour.
    fn match_palette(palette: &[[f32; 3]]) -> Vec<(usize, f32)> {
        palette
            .iter()
            .map(|&c| {
                (0..TRUTH.len())
                    .map(|t| (t, delta_e76(srgb_to_lab(c), srgb_to_lab(TRUTH[t]))))
                    .fold((0, f32::INFINITY), |b, x| if x.1 < b.1 { x } else { b })
            })
            .collect()
    }

    #[test]
    fn recovers_palette_labels_lines_and_decals() {
        let n = 192;
        let (views, truths, decals) = sheet(n);
        let job = Job::new();
        let (dec, log) = decompose(
            &views,
            &decals,
            &DarkStrokes::default(),
            &DecomposeConfig::default(),
            &job,
        )
        .unwrap();
        eprintln!("log: {log:?}");
        // Palette: four colours, one per true colour, each within delta E 3.
        let matched = match_palette(&dec.palette);
        eprintln!("palette: {:?} matched {matched:?}", dec.palette);
        assert_eq!(dec.palette.len(), 4);
        let mut seen: Vec<usize> = matched.iter().map(|m| m.0).collect();
        seen.sort();
        assert_eq!(seen, vec![0, 1, 2, 3]);
        assert!(matched.iter().all(|m| m.1 < 3.0), "{matched:?}");
        for (k, (dv, t)) in dec.views.iter().zip(&truths).enumerate() {
            // Labels, including under lines and the decal.
            let (mut right, mut total, mut under_right, mut under_total) = (0, 0, 0, 0);
            for i in 0..n * n {
                if views[k].mask.data[i] == 0 {
                    assert_eq!(dv.labels[i], BACKGROUND);
                    assert_eq!(dv.colour.data[i][3], 0.0);
                    continue;
                }
                let l = dv.labels[i] as usize;
                assert!(l < dec.palette.len());
                let ok = matched[l].0 as u32 == t.labels[i];
                total += 1;
                right += ok as usize;
                if t.lines[i] {
                    under_total += 1;
                    under_right += ok as usize;
                }
                assert_eq!(&dv.colour.data[i][..3], &dec.palette[l][..]);
            }
            let acc = right as f64 / total as f64;
            let under = under_right as f64 / under_total as f64;
            eprintln!("view {k}: label accuracy {acc:.4}, under lines {under:.4}");
            assert!(acc > 0.98, "view {k} label accuracy {acc}");
            assert!(under > 0.95, "view {k} accuracy under lines {under}");
            // Lines against the drawn strokes (eyes excluded: they are dark
            // decals the extractor sees as strokes, which is fine).
            let (mut tp, mut fp, mut fn_) = (0, 0, 0);
            for i in 0..n * n {
                if t.eyes[i] {
                    continue;
                }
                match (t.lines[i], dv.lines.data[i] != 0) {
                    (true, true) => tp += 1,
                    (true, false) => fn_ += 1,
                    (false, true) => fp += 1,
                    _ => {}
                }
            }
            let recall = tp as f64 / (tp + fn_) as f64;
            let precision = tp as f64 / (tp + fp) as f64;
            eprintln!("view {k}: line recall {recall:.4} precision {precision:.4}");
            assert!(
                recall > 0.98 && precision > 0.95,
                "view {k}: {recall} {precision}"
            );
        }
        // Decal: background = head, eye centres recovered, nothing far from
        // the eyes kept.
        let d = &dec.decals[0];
        assert_eq!(matched[d.background_label as usize].0, 1);
        let kept: BTreeSet<usize> = d
            .pixels
            .iter()
            .map(|(p, _)| p[0] as usize + n * p[1] as usize)
            .collect();
        let eyes = &truths[0].eyes;
        let eye_count = eyes.iter().filter(|&&e| e).count();
        let found = (0..n * n).filter(|&i| eyes[i] && kept.contains(&i)).count();
        let near_eye = |i: usize| {
            let (x, y) = ((i % n) as isize, (i / n) as isize);
            (-1..=1).any(|dy| (-1..=1).any(|dx| eyes[(x + dx) as usize + n * (y + dy) as usize]))
        };
        let stray = kept.iter().filter(|&&i| !near_eye(i)).count();
        eprintln!(
            "decal: {found}/{eye_count} eye pixels, {} kept, {stray} stray",
            kept.len()
        );
        assert!(found as f64 >= 0.95 * eye_count as f64);
        assert_eq!(stray, 0);
        for (p, c) in &d.pixels {
            let px = views[0].image.pixel(p[0] as usize, p[1] as usize);
            assert_eq!(c, &[px[0], px[1], px[2]]);
        }
    }

    #[test]
    fn deterministic_across_runs_and_thread_counts() {
        let (views, _, decals) = sheet(96);
        let run = || {
            decompose(
                &views,
                &decals,
                &DarkStrokes::default(),
                &DecomposeConfig::default(),
                &Job::new(),
            )
            .unwrap()
            .0
        };
        let a = run();
        let b = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(run);
        assert_eq!(a.palette, b.palette);
        for (x, y) in a.views.iter().zip(&b.views) {
            assert_eq!(x.labels, y.labels);
            assert_eq!(x.lines, y.lines);
        }
        assert_eq!(a.decals[0].pixels, b.decals[0].pixels);
    }

    struct Fixed(Vec<f32>);
    impl LinesProvider for Fixed {
        fn name(&self) -> &str {
            "fixed"
        }
        fn lines(&self, _: &Image) -> Result<Vec<f32>> {
            Ok(self.0.clone())
        }
    }

    /// Cancels its job the first time it is asked for lines.
    struct Canceller<'a>(&'a Job);
    impl LinesProvider for Canceller<'_> {
        fn name(&self) -> &str {
            "canceller"
        }
        fn lines(&self, image: &Image) -> Result<Vec<f32>> {
            self.0.cancel();
            Ok(vec![0.0; image.width * image.height])
        }
    }

    #[test]
    fn cancellation_and_bad_provider_answers() {
        let n = 48;
        let (views, _, _) = sheet(n);
        let cfg = DecomposeConfig::default();
        let job = Job::new();
        assert_eq!(
            decompose(&views, &[], &Canceller(&job), &cfg, &job).unwrap_err(),
            Error::Cancelled
        );
        for bad in [
            vec![0.0; n * n - 1],
            vec![f32::NAN; n * n],
            vec![2.0; n * n],
        ] {
            let e = decompose(&views, &[], &Fixed(bad), &cfg, &Job::new()).unwrap_err();
            assert!(matches!(e, Error::Provider(_)), "{e}");
        }
    }

    #[test]
    fn rejects_drawings_without_flat_colours() {
        let n = 96;
        let (views, _, _) = sheet(n);
        let cfg = DecomposeConfig::default();
        let none = Fixed(vec![0.0; n * n]);
        // A smooth hue ramp across the character.
        let mut ramp = views.clone();
        for v in ramp.iter_mut() {
            for (i, p) in v.image.data.iter_mut().enumerate() {
                let t = (i % n) as f32 / n as f32;
                let u = (i / n) as f32 / n as f32;
                *p = [t, 0.5 + 0.4 * (6.0 * u).sin(), 1.0 - t, 1.0];
            }
        }
        let e = decompose(&ramp, &[], &none, &cfg, &Job::new()).unwrap_err();
        eprintln!("ramp: {e}");
        assert!(
            matches!(e, Error::Input(ref m) if m.contains("flat")),
            "{e}"
        );
        // Photographic noise.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut photo = views.clone();
        for v in photo.iter_mut() {
            for p in v.image.data.iter_mut() {
                *p = [rng.random(), rng.random(), rng.random(), 1.0];
            }
        }
        let e = decompose(&photo, &[], &none, &cfg, &Job::new()).unwrap_err();
        eprintln!("photo: {e}");
        assert!(
            matches!(e, Error::Input(ref m) if m.contains("flat")),
            "{e}"
        );
    }

    #[test]
    fn validation_names_each_problem() {
        let n = 32;
        let (views, _, decals) = sheet(n);
        let msg = |v: &[SheetView], d: &[DecalMask]| match validate_views(v, d) {
            Err(Error::Input(m)) => m,
            other => panic!("expected an input error, got {other:?}"),
        };
        assert!(validate_views(&views, &decals).is_ok());
        assert!(msg(&[], &[]).contains("at least one"));
        let mut v = views.clone();
        v[2].image = Image::filled(n + 1, n, [1.0; 4]).unwrap();
        assert!(msg(&v, &[]).contains("drawing 2 is 33x32"));
        let mut v = views.clone();
        v[1].mask = Mask::empty(n, n + 2).unwrap();
        assert!(msg(&v, &[]).contains("mask of drawing 1"));
        let mut v = views.clone();
        v[1].mask = Mask::empty(n, n).unwrap();
        assert!(msg(&v, &[]).contains("empty"));
        let mut v = views.clone();
        v[0].image.data[5][1] = f32::NAN;
        assert!(msg(&v, &[]).contains("(5, 0)"));
        let mut v = views.clone();
        v[0].image.data[6][0] = 1.5;
        assert!(msg(&v, &[]).contains("[0, 1]"));
        let mut v = views.clone();
        v[2].yaw_deg = 360.0;
        assert!(msg(&v, &[]).contains("same yaw"));
        let mut d = decals.clone();
        d[0].view = 3;
        assert!(msg(&views, &d).contains("refers to drawing 3"));
        let mut d = decals.clone();
        d[0].mask = Mask::empty(n - 1, n).unwrap();
        assert!(msg(&views, &d).contains("decal mask 0 is 31x32"));
        let mut d = decals.clone();
        d[0].mask = Mask::new(n, n, (0..n * n).map(|i| (i < n) as u8).collect()).unwrap();
        assert!(msg(&views, &d).contains("no pixel inside"));
        // And a bad config is an input error too.
        let cfg = DecomposeConfig {
            potts_weight: -1.0,
            ..Default::default()
        };
        let e = decompose(&views, &[], &DarkStrokes::default(), &cfg, &Job::new()).unwrap_err();
        assert!(matches!(e, Error::Input(_)));
    }

    /// One 1024x1024 drawing (times the whole decomposition). Run with
    /// `cargo test --release -p limber-core --lib decompose::tests::time_1024 -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn time_1024() {
        let (v, _) = drawing(1024, 0, 1);
        let t = Instant::now();
        let (dec, log) = decompose(
            &[v],
            &[],
            &DarkStrokes::default(),
            &DecomposeConfig::default(),
            &Job::new(),
        )
        .unwrap();
        eprintln!(
            "1024^2: {:.2} s total, palette {}, log {log:?}",
            t.elapsed().as_secs_f64(),
            dec.palette.len()
        );
    }
}
