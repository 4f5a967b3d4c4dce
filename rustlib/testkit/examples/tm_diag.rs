use limber_core::error::Result;
use limber_core::pipeline::transfer_motion::gaussians::RestGaussians;
use limber_core::pipeline::transfer_motion::model::Model;
use limber_core::pipeline::transfer_motion::objective;
use limber_testkit::synth::{self, Spec};
use limber_testkit::transfer::pair;

fn main() -> Result<()> {
    let spec = Spec {
        seed: 3,
        detail: 1.0,
        frames: 12,
    };
    let t = synth::quadruped_with(&spec)?;
    let res: u32 = std::env::var("RES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(128);
    let p = pair("same", &t, &t, res)?;
    let view = p.input.camera.view()?;
    let normals = limber_core::mesh::vertex_normals(&p.input.mesh);
    let tree = limber_core::mesh::KdTree::build(&p.input.mesh.positions)?;
    for (count, k, flat) in [
        (3000usize, 0.5f64, false),
        (3000, 0.7, true),
        (3000, 0.5, true),
        (3000, 1.0, true),
    ] {
        let mut g =
            RestGaussians::sample(&p.input.mesh, &p.input.weights, &p.input.colours, count, 0)?;
        for i in 0..g.len() {
            let q = glam::Vec3::new(
                g.rest[i][0] as f32,
                g.rest[i][1] as f32,
                g.rest[i][2] as f32,
            );
            let (v, _) = tree.nearest(q);
            let n = normals[v as usize];
            for a in 0..3 {
                g.log_scale[i][a] += k.ln();
            }
            if flat {
                g.log_scale[i][2] += 0.1f64.ln();
                let r = glam::Quat::from_rotation_arc(glam::Vec3::Z, n.normalize_or_zero());
                g.rotation[i] = [r.w as f64, r.x as f64, r.y as f64, r.z as f64];
            }
        }
        let (lo, hi) = p.input.mesh.bounds();
        let diag = f64::from((hi - lo).length());
        let model = Model::new(
            &p.input.skeleton,
            g,
            diag,
            glam::Mat4::IDENTITY,
            12,
            None,
            0,
        )?;
        let mut params = model.initial_params(1.0, &vec![[0.0; 3]; 12]);
        let nb = model.bones();
        let stride = 3 + 3 * nb;
        for f in 0..12 {
            for b in 0..nb {
                for a in 0..3 {
                    params.motion[f * stride + 3 + 3 * b + a] =
                        f64::from(t.clip.rotations[f][b][a]);
                }
            }
            for a in 0..3 {
                params.align_rotation[3 * f + a] = f64::from(t.clip.root_rotation[f][a]);
                params.align_translation[3 * f + a] =
                    f64::from(t.clip.root_translation[f][a]) / diag;
            }
        }
        let poses = model.poses(&params)?;
        let canon = model.canonical(&params)?;
        let mut ious = vec![];
        let mut err = 0.0;
        for f in 0..12 {
            let fr = model.frame(&params, &canon, &poses, f)?;
            let r = objective::render(&model, &params, &fr, &view)?;
            ious.push(objective::iou(&r.image.alpha, &p.input.video.masks[f]));
            for (h, q) in fr.heads.iter().zip(&p.source_joints[f]) {
                err += ((h[0] - f64::from(q.x)).powi(2)
                    + (h[1] - f64::from(q.y)).powi(2)
                    + (h[2] - f64::from(q.z)).powi(2))
                .sqrt();
            }
            if f == 0 {
                let sum_a: f64 = r.image.alpha.iter().map(|&v| f64::from(v)).sum();
                let sum_m: f64 = p.input.video.masks[f].iter().map(|&v| f64::from(v)).sum();
                println!("alpha area {sum_a:.0} mask area {sum_m:.0}");
            }
        }
        println!(
            "{count} x{k} flat {flat}: truth IoU {:?} joint err {:.4}",
            ious.iter()
                .map(|v| (v * 1000.0).round() / 1000.0)
                .collect::<Vec<_>>(),
            err / (12.0 * nb as f64)
        );
    }
    Ok(())
}
