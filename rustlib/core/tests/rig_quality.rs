//! Rig from motion at its default settings on the procedural characters
//! whose skeleton, weights and motion are known: the discovered rig
//! reproduces the motion (RMSE under 0.5 % of the bounding-box diagonal) and
//! its joints lie near the true ones (J2B under 2.5 by MagicArticulate's
//! protocol, x100): the goals, which bench/RESULTS.md tabulates with
//! its peers. The hinged cabinet, whose hinges lie on its surface, is the
//! documented failure: its fit stays poor and the report warns.

use limber_core::job::Job;
use limber_core::pipeline::rig_from_motion::{self as rfm, metrics, Config};
use limber_core::synth;

fn rig(ch: &synth::Character) -> (rfm::Output, rfm::Report) {
    let input = rfm::Input {
        mesh: ch.mesh.clone(),
        motions: vec![rfm::Motion::example(
            "clip",
            ch.clip.fps,
            rfm::Ground::Grounded,
            ch.frames.clone(),
        )],
    };
    rfm::run(&input, &Config::default(), &Job::new()).unwrap()
}

/// J2B (x100) of the discovered rig against the character's true skeleton.
fn j2b(ch: &synth::Character, out: &rfm::Output) -> f64 {
    let (lo, hi) = ch.mesh.bounds();
    let frame = metrics::MetricFrame::from_bounds(lo, hi);
    let truth = metrics::SkeletonGeometry::from_parents(ch.skeleton.rest_heads(), &ch.skeleton.parents);
    let mut joints = out.heads.clone();
    joints.extend(out.tails.iter().copied());
    let n = out.heads.len();
    let found = metrics::SkeletonGeometry {
        joints,
        bones: (0..n).map(|b| (b, n + b)).collect(),
    };
    metrics::skeleton_scores(&frame.apply(&found), &frame.apply(&truth)).j2b
}

fn check(ch: synth::Character) {
    let (out, report) = rig(&ch);
    let rmse = report.fit_rmse_percent_diagonal[0].unwrap();
    let j2b = j2b(&ch, &out);
    assert!(rmse < 0.5, "{}: RMSE {rmse:.3}% (goal < 0.5)", ch.name);
    assert!(j2b < 2.5, "{}: J2B {j2b:.2} (goal < 2.5)", ch.name);
    assert!(report.warnings.is_empty(), "{}: {:?}", ch.name, report.warnings);
    // Mirrored limbs come out as .L/.R pairs (the snake has none).
    let left = out.bone_names.iter().filter(|n| n.ends_with(".L")).count();
    let right = out.bone_names.iter().filter(|n| n.ends_with(".R")).count();
    assert_eq!(left, right, "{}: {:?}", ch.name, out.bone_names);
    if ch.name != "snake" {
        assert!(left >= 2, "{}: no mirrored pairs in {:?}", ch.name, out.bone_names);
    }
}

#[test]
fn biped_meets_the_goals() {
    check(synth::biped(0).unwrap());
}

#[test]
fn snake_meets_the_goals() {
    check(synth::snake(0).unwrap());
}

#[test]
fn quadruped_meets_the_goals() {
    check(synth::quadruped(0).unwrap());
}

#[test]
fn flyer_meets_the_goals() {
    check(synth::flyer(0).unwrap());
}
