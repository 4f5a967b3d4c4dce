//! Rig from motion at its default settings on the procedural characters
//! whose skeleton, weights and motion are known: the discovered rig
//! reproduces the motion (RMSE under 0.5 % of the bounding-box diagonal) and
//! its joints lie near the true ones (J2B under 2.5 by MagicArticulate's
//! protocol, x100): the goals, which bench/RESULTS.md tabulates with
//! its peers. (The hinged cabinet, whose hinges lie on its surface, is the
//! documented failure: the library's tests check that its report warns.)

use limber_core::job::Job;
use limber_core::pipeline::rig_from_motion::{self as rfm, metrics, Config};
use limber_testkit::synth;

fn rig(ch: &synth::Character) -> (rfm::Output, rfm::Report) {
    let input = rfm::Input {
        mesh: ch.mesh.clone(),
        motions: vec![rfm::Motion::example(
            "clip",
            ch.clip.fps,
            rfm::Ground::Grounded,
            ch.frames.clone(),
        )],
        // The procedural characters stand with +z up.
        up: Some(glam::Vec3::Z),
    };
    rfm::run(&input, &Config::default(), &Job::new()).unwrap()
}

/// J2B (x100) of the discovered rig against the character's true skeleton.
fn j2b(ch: &synth::Character, out: &rfm::Output) -> f64 {
    let (lo, hi) = ch.mesh.bounds();
    let frame = metrics::MetricFrame::from_bounds(lo, hi);
    let truth =
        metrics::SkeletonGeometry::from_parents(ch.skeleton.rest_heads(), &ch.skeleton.parents);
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
    assert!(
        report.warnings.is_empty(),
        "{}: {:?}",
        ch.name,
        report.warnings
    );
    // The characters are mirrored across object x = 0: limbs come out as
    // .L/.R pairs whose heads mirror across that plane (the snake has none).
    assert_eq!(report.mirror_axis, "x", "{}", ch.name);
    let (lo, hi) = ch.mesh.bounds();
    let side = (hi - lo).max_element();
    let mut pairs = 0;
    for (i, name) in out.bone_names.iter().enumerate() {
        let Some(stem) = name.strip_suffix(".L") else {
            continue;
        };
        let j = out
            .bone_names
            .iter()
            .position(|n| *n == format!("{stem}.R"))
            .unwrap_or_else(|| panic!("{}: {name} has no .R partner", ch.name));
        let mirrored = out.heads[j] * glam::Vec3::new(-1.0, 1.0, 1.0);
        assert!(out.heads[i].x > 0.0, "{}: {name} is not on +x", ch.name);
        assert!(
            (out.heads[i] - mirrored).length() < 0.05 * side,
            "{}: {name}",
            ch.name
        );
        pairs += 1;
    }
    if ch.name != "snake" {
        assert!(
            pairs >= 2,
            "{}: no mirrored pairs in {:?}",
            ch.name,
            out.bone_names
        );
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
