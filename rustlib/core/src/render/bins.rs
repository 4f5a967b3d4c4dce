//! Screen-tile binning shared by the rasteriser, the soft silhouette and the
//! Gaussian splatter: a counting sort of (tile, item) pairs, so each tile's
//! items come out in the order the caller visits them (index order for
//! triangles, which fixes the depth-tie rule; depth order for splats).

/// Items binned to tiles: `list[start[tile]..start[tile + 1]]` are the items
/// whose tile span covers `tile` (`tile = ty * tiles_x + tx`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TileBins {
    pub start: Vec<u32>,
    pub list: Vec<u32>,
}

impl TileBins {
    /// Bins `order`'s items by their inclusive tile spans
    /// `[tx0, tx1, ty0, ty1]` (`None`: covers no tile). Spans must lie inside
    /// the `tiles_x x tiles_y` grid.
    pub fn build(
        spans: &[Option<[usize; 4]>],
        order: impl Iterator<Item = usize> + Clone,
        tiles_x: usize,
        tiles_y: usize,
    ) -> Self {
        let mut start = vec![0u32; tiles_x * tiles_y + 1];
        for i in order.clone() {
            if let Some([x0, x1, y0, y1]) = spans[i] {
                for ty in y0..=y1 {
                    for tx in x0..=x1 {
                        start[ty * tiles_x + tx + 1] += 1;
                    }
                }
            }
        }
        for i in 1..start.len() {
            start[i] += start[i - 1];
        }
        let mut fill = start.clone();
        let mut list = vec![0u32; start[tiles_x * tiles_y] as usize];
        for i in order {
            if let Some([x0, x1, y0, y1]) = spans[i] {
                for ty in y0..=y1 {
                    for tx in x0..=x1 {
                        let slot = &mut fill[ty * tiles_x + tx];
                        list[*slot as usize] = i as u32;
                        *slot += 1;
                    }
                }
            }
        }
        Self { start, list }
    }

    /// The items of `tile`, in visiting order.
    pub fn items(&self, tile: usize) -> &[u32] {
        &self.list[self.start[tile] as usize..self.start[tile + 1] as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn items_land_in_every_covered_tile_in_visiting_order() {
        let spans = vec![
            Some([0, 1, 0, 0]),
            None,
            Some([1, 1, 0, 1]),
            Some([0, 0, 1, 1]),
        ];
        let bins = TileBins::build(&spans, 0..4, 2, 2);
        assert_eq!(bins.items(0), &[0]);
        assert_eq!(bins.items(1), &[0, 2]);
        assert_eq!(bins.items(2), &[3]);
        assert_eq!(bins.items(3), &[2]);
        let reversed = TileBins::build(&spans, [3usize, 2, 1, 0].into_iter(), 2, 2);
        assert_eq!(reversed.items(1), &[2, 0]);
    }
}
