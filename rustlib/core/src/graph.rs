//! Graph algorithms: minimum spanning trees and tree rooting (RfM Sec. 4.1),
//! DBSCAN (RfM's post-process), HDBSCAN (Campello, Moulavi & Sander 2013; the
//! model-sheet palette, paper 003 Sec. 4), Boykov-Kolmogorov max-flow and
//! alpha-expansion (Boykov, Veksler & Zabih 2001; paper 003 Eq. 2 and 15).
//!
//! Every routine is deterministic: ties are broken by index, parallel loops
//! use fixed chunks and reduce in a fixed order.

pub mod alpha;
pub mod dbscan;
pub mod hdbscan;
pub mod maxflow;
pub mod mst;

pub use alpha::{alpha_expansion, grid_edges, icm, potts_energy, AlphaExpansion, PottsEdge};
pub use dbscan::dbscan;
pub use hdbscan::{hdbscan, HdbscanConfig};
pub use maxflow::{edmonds_karp, MaxFlow};
pub use mst::{mst_dense, mst_graph, mst_points, root_tree, RootedTree, TreeEdge};

use crate::error::{Error, Result};

/// Checks a flat point array (`rows x dim`, rows first) and returns its row
/// count.
pub(crate) fn point_rows(points: &[f64], dim: usize, what: &str) -> Result<usize> {
    if dim == 0 {
        return Err(Error::input(format!(
            "{what}: dimension must be at least 1"
        )));
    }
    if points.len() % dim != 0 {
        return Err(Error::input(format!(
            "{what}: {} coordinates do not split into points of dimension {dim}",
            points.len()
        )));
    }
    if let Some(i) = points.iter().position(|v| !v.is_finite()) {
        return Err(Error::input(format!(
            "{what}: point {} has a non-finite coordinate",
            i / dim
        )));
    }
    Ok(points.len() / dim)
}

/// Euclidean distance between rows `i` and `j` of a flat point array.
#[inline]
pub(crate) fn row_distance(points: &[f64], dim: usize, i: usize, j: usize) -> f64 {
    let a = &points[i * dim..(i + 1) * dim];
    let b = &points[j * dim..(j + 1) * dim];
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}
