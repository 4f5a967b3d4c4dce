//! LBS forward + backward timing (issue 3): 20k vertices x 60 bones x 32
//! frames, 4 influences, f32. Run by `bench/bench_lbs.py`, which times the
//! numpy peer in the same run; prints one JSON line.
//!
//! `cargo run --release -p limber-core --example bench_lbs [-- VERTS BONES FRAMES REPS]`

use std::time::Instant;

use limber_core::skel::lbs::{lbs_backward, lbs_forward, LbsInput};
use limber_core::skel::{Affine, SparseWeights, V3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let n = *args.first().unwrap_or(&20_000);
    let nb = *args.get(1).unwrap_or(&60);
    let nf = *args.get(2).unwrap_or(&32);
    let reps = *args.get(3).unwrap_or(&10);
    let k = 4;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let rest: Vec<V3<f32>> = (0..n)
        .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
        .collect();
    let mut indices = Vec::with_capacity(n * k);
    let mut values = Vec::with_capacity(n * k);
    for _ in 0..n {
        for _ in 0..k {
            indices.push(rng.random_range(0..nb as u32));
            values.push(rng.random_range(0.05f32..1.0));
        }
    }
    let weights = SparseWeights::new(k, nb, indices, values)?.normalised();
    let rand_affine = |rng: &mut ChaCha8Rng| Affine::<f32> {
        m: std::array::from_fn(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0))),
        t: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
    };
    let skinning: Vec<Affine<f32>> = (0..nf * nb).map(|_| rand_affine(&mut rng)).collect();
    let roots: Vec<Affine<f32>> = (0..nf).map(|_| rand_affine(&mut rng)).collect();
    let input = LbsInput {
        rest: &rest,
        weights: &weights,
        skinning: &skinning,
        world_from_root: &roots,
    };
    let d_out: Vec<V3<f32>> = (0..n * nf)
        .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
        .collect();
    let mut fwd = Vec::new();
    let mut bwd = Vec::new();
    let mut checksum = 0.0f64;
    for _ in 0..reps + 1 {
        let t0 = Instant::now();
        let out = lbs_forward(&input)?;
        let t1 = Instant::now();
        let grad = lbs_backward(&input, &d_out)?;
        let t2 = Instant::now();
        checksum = out[0][0] as f64 + grad.skinning[0].m[0][0] as f64 + grad.weights[0] as f64;
        fwd.push((t1 - t0).as_secs_f64());
        bwd.push((t2 - t1).as_secs_f64());
    }
    // Drop the warm-up run; report medians.
    let median = |v: &mut Vec<f64>| {
        v.remove(0);
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    let (f, b) = (median(&mut fwd), median(&mut bwd));
    println!(
        "{{\"vertices\": {n}, \"bones\": {nb}, \"frames\": {nf}, \"influences\": {k}, \"threads\": {}, \"forward_s\": {f:.6}, \"backward_s\": {b:.6}, \"total_s\": {:.6}, \"checksum\": {checksum}}}",
        rayon::current_num_threads(),
        f + b
    );
    Ok(())
}
