//! Connected components of a [`Mask`] with 4- or 8-connectivity. Labels are
//! 1, 2, ... in the raster order (x fastest, row 0 first) of each
//! component's first pixel, like `skimage.measure.label`; 0 is background.
//! Two-pass union-find: the first pass links each set pixel to its already
//! visited neighbours, the second numbers the roots in order of first
//! appearance. Sequential, so trivially deterministic.

use super::Mask;
use serde::{Deserialize, Serialize};

/// Which neighbours touch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Connectivity {
    /// Edge neighbours only.
    Four,
    /// Edge and corner neighbours.
    Eight,
}

/// A labelling of a mask.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Components {
    pub width: usize,
    pub height: usize,
    /// Per pixel: 0 background, else the component label in 1..=count.
    pub labels: Vec<u32>,
    /// Number of components.
    pub count: usize,
    /// Pixel count of component `k + 1` at index k.
    pub sizes: Vec<usize>,
}

fn find(parent: &mut [u32], mut a: u32) -> u32 {
    while parent[a as usize] != a {
        // Path halving keeps the trees shallow.
        let grand = parent[parent[a as usize] as usize];
        parent[a as usize] = grand;
        a = grand;
    }
    a
}

fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    // The smaller index (earlier in raster order) becomes the root.
    if ra < rb {
        parent[rb as usize] = ra;
    } else if rb < ra {
        parent[ra as usize] = rb;
    }
}

/// Labels the connected components of `mask` (see the module docs).
pub fn label_components(mask: &Mask, connectivity: Connectivity) -> Components {
    let (w, h) = (mask.width, mask.height);
    let n = w * h;
    let mut parent: Vec<u32> = (0..n as u32).collect();
    let set = |x: usize, y: usize| mask.data[x + w * y] != 0;
    for y in 0..h {
        for x in 0..w {
            if !set(x, y) {
                continue;
            }
            let i = (x + w * y) as u32;
            if x > 0 && set(x - 1, y) {
                union(&mut parent, i, i - 1);
            }
            if y > 0 {
                if set(x, y - 1) {
                    union(&mut parent, i, i - w as u32);
                }
                if connectivity == Connectivity::Eight {
                    if x > 0 && set(x - 1, y - 1) {
                        union(&mut parent, i, i - w as u32 - 1);
                    }
                    if x + 1 < w && set(x + 1, y - 1) {
                        union(&mut parent, i, i - w as u32 + 1);
                    }
                }
            }
        }
    }
    let mut labels = vec![0u32; n];
    let mut label_of_root = vec![0u32; n];
    let mut sizes = Vec::new();
    for i in 0..n {
        if mask.data[i] == 0 {
            continue;
        }
        let r = find(&mut parent, i as u32) as usize;
        if label_of_root[r] == 0 {
            sizes.push(0);
            label_of_root[r] = sizes.len() as u32;
        }
        labels[i] = label_of_root[r];
        sizes[labels[i] as usize - 1] += 1;
    }
    Components {
        width: w,
        height: h,
        labels,
        count: sizes.len(),
        sizes,
    }
}

/// Flood-fill twin of [`label_components`] for tests.
pub fn label_components_reference(mask: &Mask, connectivity: Connectivity) -> Components {
    let (w, h) = (mask.width as i64, mask.height as i64);
    let mut labels = vec![0u32; mask.data.len()];
    let mut sizes = Vec::new();
    let steps: &[(i64, i64)] = match connectivity {
        Connectivity::Four => &[(1, 0), (-1, 0), (0, 1), (0, -1)],
        Connectivity::Eight => &[
            (1, 0),
            (-1, 0),
            (0, 1),
            (0, -1),
            (1, 1),
            (1, -1),
            (-1, 1),
            (-1, -1),
        ],
    };
    for start in 0..mask.data.len() {
        if mask.data[start] == 0 || labels[start] != 0 {
            continue;
        }
        sizes.push(0usize);
        let label = sizes.len() as u32;
        let mut stack = vec![start];
        labels[start] = label;
        while let Some(i) = stack.pop() {
            sizes[label as usize - 1] += 1;
            let (x, y) = (i as i64 % w, i as i64 / w);
            for &(dx, dy) in steps {
                let (xx, yy) = (x + dx, y + dy);
                if xx >= 0 && yy >= 0 && xx < w && yy < h {
                    let j = (xx + w * yy) as usize;
                    if mask.data[j] == 1 && labels[j] == 0 {
                        labels[j] = label;
                        stack.push(j);
                    }
                }
            }
        }
    }
    Components {
        width: mask.width,
        height: mask.height,
        labels,
        count: sizes.len(),
        sizes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn matches_flood_fill_on_random_masks() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        for &p in &[0.2, 0.45, 0.6, 0.9] {
            let m = Mask::new(
                31,
                19,
                (0..31 * 19).map(|_| rng.random_bool(p) as u8).collect(),
            )
            .unwrap();
            for c in [Connectivity::Four, Connectivity::Eight] {
                assert_eq!(
                    label_components(&m, c),
                    label_components_reference(&m, c),
                    "{p} {c:?}"
                );
            }
        }
    }

    #[test]
    fn diagonal_touch_depends_on_connectivity() {
        // #.#.#
        // .##.#   a corner pixel touching a U whose arms join at the bottom.
        // ..###
        let m = Mask::new(5, 3, vec![1, 0, 1, 0, 1, 0, 1, 1, 0, 1, 0, 0, 1, 1, 1]).unwrap();
        let four = label_components(&m, Connectivity::Four);
        let eight = label_components(&m, Connectivity::Eight);
        assert_eq!(four.count, 2);
        assert_eq!(eight.count, 1);
        // Labels follow the raster order of first pixels.
        assert_eq!(four.labels[0], 1);
        assert_eq!(four.labels[2], 2);
        assert_eq!(four.labels[4], 2);
        assert_eq!(four.sizes.iter().sum::<usize>(), m.count());
    }
}
