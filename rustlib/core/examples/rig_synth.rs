//! Rigs one procedural character from its own animation and prints the
//! report and skeleton scores as JSON:
//! `cargo run --release -p limber-core --example rig_synth -- biped [config.json]
//! [--detail D] [--frames F]`.

use limber_core::pipeline::rig_from_motion::{self as rfm, metrics};
use limber_core::Job;
use limber_testkit::synth;

/// `rig_synth NAME [CONFIG.json] [--detail D] [--frames F]`: the character
/// at mesh detail D (segment and ring counts times D) and a clip of F frames.
fn main() {
    let mut positional = Vec::new();
    let mut spec = synth::Spec::new(0);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let value = |args: &mut dyn Iterator<Item = String>| {
            args.next().unwrap_or_else(|| {
                eprintln!("{a} needs a value");
                std::process::exit(2)
            })
        };
        match a.as_str() {
            "--detail" => spec.detail = parse_or_exit(&value(&mut args), "--detail"),
            "--frames" => spec.frames = parse_or_exit(&value(&mut args), "--frames"),
            _ => positional.push(a),
        }
    }
    let which = positional.first().map(String::as_str).unwrap_or("snake");
    let config: rfm::Config = match positional.get(1) {
        Some(p) => match std::fs::read_to_string(p)
            .map_err(|e| e.to_string())
            .and_then(|s| serde_json::from_str(&s).map_err(|e| e.to_string()))
        {
            Ok(c) => c,
            Err(e) => {
                eprintln!("bad config: {e}");
                std::process::exit(2);
            }
        },
        None => rfm::Config::default(),
    };
    let ch = match synth::character(which, &spec) {
        Some(Ok(c)) => c,
        Some(Err(e)) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
        None => {
            eprintln!("unknown character '{which}' (biped, snake, quadruped, flyer, hinged_box)");
            std::process::exit(2);
        }
    };
    let input = rfm::Input {
        mesh: ch.mesh.clone(),
        motions: vec![rfm::Motion::example(
            "clip",
            ch.clip.fps,
            rfm::Ground::Grounded,
            ch.frames.clone(),
        )],
        up: None,
    };
    let t = std::time::Instant::now();
    match rfm::run(&input, &config, &Job::new()) {
        Ok((out, report)) => {
            let (lo, hi) = ch.mesh.bounds();
            let frame = metrics::MetricFrame::from_bounds(lo, hi);
            let truth = metrics::SkeletonGeometry::from_parents(
                ch.skeleton.rest_heads(),
                &ch.skeleton.parents,
            );
            let mut joints = out.heads.clone();
            let mut bones_idx = Vec::new();
            for (b, p) in out.parents.iter().enumerate() {
                joints.push(out.tails[b]);
                let _ = p;
                bones_idx.push((b, out.heads.len() + b));
            }
            let pred = metrics::SkeletonGeometry {
                joints,
                bones: bones_idx,
            };
            let scores = metrics::skeleton_scores(&frame.apply(&pred), &frame.apply(&truth));
            println!(
                "{}",
                serde_json::json!({
                    "character": which,
                    "vertices": ch.mesh.vertex_count(),
                    "frames": ch.frames.len(),
                    "seconds": t.elapsed().as_secs_f64(),
                    "scores": scores,
                    "bones": out.bone_names,
                    "heads": out.heads.iter().map(|p| p.to_array()).collect::<Vec<_>>(),
                    "tails": out.tails.iter().map(|p| p.to_array()).collect::<Vec<_>>(),
                    "true_joints": ch.skeleton.names.iter().zip(ch.skeleton.rest_heads()).map(|(n, p)| (n.clone(), p.to_array())).collect::<Vec<_>>(),
                    "report": report
                })
            );
        }
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}

fn parse_or_exit<T: std::str::FromStr>(text: &str, flag: &str) -> T {
    text.parse().unwrap_or_else(|_| {
        eprintln!("{flag}: cannot read '{text}'");
        std::process::exit(2)
    })
}
