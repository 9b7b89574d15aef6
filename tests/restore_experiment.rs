//! The paper's restoration experiment: kriging must be the most accurate method on each hiding
//! scheme of the synthetic fruit; on the real RealSense depth (SKIP where absent) it runs and reports.

mod common;

use citrus_loc::Backend;
use citrus_loc::restore::depth_io::{DepthReadOptions, read_depth};
use citrus_loc::restore::experiment::{
    HideScheme, SyntheticOptions, find_valid_windows, run_experiment, synthetic_fruits,
};
use citrus_loc::restore::{Method, RestoreOptions};

#[test]
fn kriging_is_the_most_accurate_on_every_synthetic_scheme() {
    let cases = synthetic_fruits(&SyntheticOptions::default());
    let opts = RestoreOptions { backend: Backend::Cpu, ..Default::default() };
    let t = run_experiment(&cases, &Method::ALL, &opts).unwrap();
    println!("synthetic ({} fruit):\n{}", t.cases, t.to_markdown());
    let mean = t.row(Method::Kriging, None).unwrap().mae_mm;
    assert!(mean < 4.5, "mean MAE {mean} mm");
    for s in HideScheme::ALL {
        let kr = t.row(Method::Kriging, Some(s)).unwrap();
        assert_eq!(kr.covered_px, kr.hidden_px, "kriging fills every hidden pixel");
        for m in &Method::ALL[1..] {
            let r = t.row(*m, Some(s)).unwrap();
            // A baseline that restores nothing on a scheme (RealSense modes whose source
            // neighbours are all hidden) loses by definition; otherwise compare its MAE over the
            // pixels it did fill with kriging's MAE over all of them.
            assert!(
                r.covered_px == 0 || kr.mae_mm < r.mae_mm,
                "{}: kriging {:.3} mm vs {} {:.3} mm",
                s.name(),
                kr.mae_mm,
                m.name(),
                r.mae_mm
            );
        }
        // Sensor noise of 1.5 mm alone gives an MAE of 1.2 mm against the noisy truth; the rim of
        // a cap (unbounded slope) and extrapolation into the right half cost more.
        assert!(kr.mae_mm < 8.0, "{}: {}", s.name(), kr.mae_mm);
    }
}

#[test]
fn experiment_on_real_realsense_depth() {
    for (name, window) in [("depth/trunk_depth_mm.png", 32), ("depth/kiwi_canopy_depth_mm.png", 48)] {
        let Some(p) = common::shared_data("experiment_on_real_realsense_depth", name) else {
            continue;
        };
        let map = read_depth(&p, &DepthReadOptions::default()).unwrap();
        let cases = find_valid_windows(&map, name, window, 16, 120.0);
        assert!(!cases.is_empty(), "{name}: no fully valid window");
        let opts = RestoreOptions { backend: Backend::Cpu, ..Default::default() };
        let t = run_experiment(&cases, &Method::ALL, &opts).unwrap();
        println!("{name} ({} windows of {window} px):\n{}", t.cases, t.to_markdown());
        let kr = t.row(Method::Kriging, None).unwrap();
        assert_eq!(kr.covered_px, kr.hidden_px);
        assert!(kr.mae_mm.is_finite() && kr.mae_mm < 50.0, "{name}: {}", kr.mae_mm);
    }
}
