//! The colour proposals on hard orchard scenes (`synth::orchard`): recall and precision floors on seeds
//! the detector was not tuned on (tuning used seeds 1..=20; these are 2001..), so that a regression
//! of the detector fails here; and the split of a rendered touching pair.

use citrus_loc::detect::ColourProposals;
use citrus_loc::synth::orchard::{BoxCounts, Conditions, OrchardConfig, generate_orchard, hard_scene};

fn counts(cond: Conditions, seeds: std::ops::Range<u64>, depth: bool) -> BoxCounts {
    let det = ColourProposals::default();
    let mut c = BoxCounts::default();
    for seed in seeds {
        let s = hard_scene(seed, cond).expect("scene");
        let sc = &s.scene;
        let d = if depth {
            det.detect_with(&sc.rgb, Some(&sc.depth_mm), Some(&sc.camera)).expect("detect")
        } else {
            det.detect(&sc.rgb).expect("detect")
        };
        c = c + s.score_boxes(&d, 0.5, 0.2);
    }
    c
}

#[test]
fn hard_scenes_keep_their_recall_and_precision() {
    let c = counts(Conditions::all(), 2001..2005, true);
    println!("all conditions, depth: {c:?} P {:.3} R {:.3}", c.precision(), c.recall());
    // Measured 2026-12-22 on these seeds (39 of 40 found, 2 false): the floors sit a few fruit below.
    assert!(c.recall() >= 0.85 && c.precision() >= 0.85, "{c:?}");
}

#[test]
fn clusters_alone_are_split() {
    let c = counts(Conditions::parse("clusters").unwrap(), 2001..2004, false);
    println!("clusters, no depth: {c:?} P {:.3} R {:.3}", c.precision(), c.recall());
    // Measured 2026-12-22: 24 of 29 found, 2 false.
    assert!(c.recall() >= 0.7 && c.precision() >= 0.8, "{c:?}");
}

#[test]
fn distractors_are_rejected() {
    let c = counts(Conditions::parse("distractors,shadows").unwrap(), 2001..2004, false);
    println!("distractors and shadows: {c:?} P {:.3} R {:.3}", c.precision(), c.recall());
    assert!(c.recall() >= 0.9 && c.precision() >= 0.9, "{c:?}");
}

#[test]
fn a_rendered_touching_pair_gets_two_boxes() {
    // One cluster of two touching fruit, nothing else in the way.
    let cfg = OrchardConfig {
        seed: 11,
        n_fruit: 2,
        cluster_size: (2, 2),
        occluded_share: 0.0,
        conditions: Conditions::parse("clusters").unwrap(),
        ..Default::default()
    };
    let s = generate_orchard(&cfg).unwrap();
    let d = ColourProposals::default().detect(&s.scene.rgb).unwrap();
    let c = s.score_boxes(&d, 0.5, 0.0);
    assert_eq!((c.tp, c.fp, c.fn_), (2, 0, 0), "{d:?}");
}
