//! The colour proposals on hard orchard scenes (`synth::orchard`), per condition: each condition alone,
//! all of them together, and none; boxes matched one to one at IoU 0.5 (a fruit under a fifth visible
//! need not be found). Also the easy scenes of `synth::generate`.
//!
//! `cargo run --release --example colour_orchard_bench -- [scenes] [first seed] [--rgb-only]`
//! (defaults: 10 scenes from seed 1001, the held-out seeds; the detector was tuned on seeds 1..=20).
//! `--rgb-only` runs without depth and camera; `COLOUR_BENCH_SETS="clusters,shadows;all"` runs only
//! those rows.

use citrus_loc::detect::ColourProposals;
use citrus_loc::synth::orchard::{BoxCounts, Conditions, OrchardScene, hard_scene};
use citrus_loc::synth::{SceneConfig, generate};
use std::time::Instant;

/// This thread's CPU time so far, ms (Linux `schedstat`; wall time where it cannot be read): the
/// machine is shared, and waiting for a core is not the detector's time.
fn cpu_ms(wall0: Instant) -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse::<f64>().ok()))
        .map_or_else(|| wall0.elapsed().as_secs_f64() * 1e3, |ns| ns * 1e-6)
}

fn run(det: &ColourProposals, s: &OrchardScene, rgb_only: bool) -> citrus_loc::Result<BoxCounts> {
    let sc = &s.scene;
    let d =
        if rgb_only { det.detect(&sc.rgb)? } else { det.detect_with(&sc.rgb, Some(&sc.depth_mm), Some(&sc.camera))? };
    Ok(s.score_boxes(&d, 0.5, 0.2))
}

/// Writes the frame, its detections and its truth (`DIR/NAME.png`, `DIR/NAME.json`) to look at.
fn dump(
    det: &ColourProposals,
    s: &OrchardScene,
    rgb_only: bool,
    dir: &std::path::Path,
    name: &str,
) -> citrus_loc::Result<()> {
    let sc = &s.scene;
    let d =
        if rgb_only { det.detect(&sc.rgb)? } else { det.detect_with(&sc.rgb, Some(&sc.depth_mm), Some(&sc.camera))? };
    citrus_loc::image_io::save_rgb_png(&dir.join(format!("{name}.png")), &sc.rgb)?;
    if std::env::var_os("COLOUR_BENCH_DEPTH").is_some() {
        let raw: Vec<u8> = sc.depth_mm.iter().flat_map(|z| z.to_le_bytes()).collect();
        std::fs::write(dir.join(format!("{name}.f32")), raw).map_err(|e| citrus_loc::Error::io(dir, e))?;
    }
    let j = serde_json::json!({ "detections": d, "truth": sc.fruits, "extra": s.extra });
    citrus_loc::files::write_json(&dir.join(format!("{name}.json")), &j)
}

fn main() -> citrus_loc::Result<()> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let rgb_only = args.iter().any(|a| a == "--rgb-only");
    args.retain(|a| a != "--rgb-only");
    let n: u64 = args.first().and_then(|a| a.parse().ok()).unwrap_or(10);
    let seed0: u64 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(1001);
    let det = ColourProposals::default();
    let wall0 = Instant::now();
    let mut sets: Vec<(String, Conditions)> = vec![("none".into(), Conditions::none())];
    sets.extend(Conditions::NAMES.iter().map(|&c| (c.to_string(), Conditions::only(c).expect("a known name"))));
    sets.push(("all".into(), Conditions::all()));
    // `COLOUR_BENCH_SETS="clusters,shadows;all"`: only these rows (each a `Conditions::parse` list).
    if let Ok(list) = std::env::var("COLOUR_BENCH_SETS") {
        sets =
            list.split(';').map(|l| Ok((l.to_string(), Conditions::parse(l)?))).collect::<citrus_loc::Result<_>>()?;
    }
    println!("condition     scenes  fruit  TP  FP  FN  ignored  precision  recall  CPU ms/frame");
    for (name, cond) in sets {
        let mut c = BoxCounts::default();
        let mut ms = 0.0;
        for seed in seed0..seed0 + n {
            let s = hard_scene(seed, cond)?;
            let t0 = cpu_ms(wall0);
            c = c + run(&det, &s, rgb_only)?;
            ms += cpu_ms(wall0) - t0;
            if let Some(dir) = std::env::var_os("COLOUR_BENCH_DUMP") {
                dump(&det, &s, rgb_only, std::path::Path::new(&dir), &format!("{name}_{seed}"))?;
            }
        }
        let fruit = c.tp + c.fn_ + c.ignored;
        println!(
            "{name:<12}  {n:6}  {fruit:5}  {:3} {:3} {:3}  {:7}  {:9.3}  {:6.3}  {:8.1}",
            c.tp,
            c.fp,
            c.fn_,
            c.ignored,
            c.precision(),
            c.recall(),
            ms / n as f64
        );
    }
    // The easy scenes: every fruit apart, so one to one at IoU 0.5 against the full box.
    let (mut tp, mut total, mut boxes) = (0, 0, 0);
    for seed in seed0..seed0 + n {
        let s = generate(&SceneConfig { seed, ..Default::default() })?;
        let d =
            if rgb_only { det.detect(&s.rgb)? } else { det.detect_with(&s.rgb, Some(&s.depth_mm), Some(&s.camera))? };
        let wrapped = OrchardScene {
            extra: s.fruits.iter().map(|_| Default::default()).collect(),
            scene: s,
            conditions: Conditions::none(),
        };
        let c = wrapped.score_boxes(&d, 0.5, 0.0);
        (tp, total, boxes) = (tp + c.tp, total + c.tp + c.fn_, boxes + d.len());
    }
    println!("easy scenes: {tp} of {total} fruit found, {boxes} boxes");
    photos(&det)
}

/// The real photos with YOLO labels beside them (`$COLOUR_BENCH_PHOTOS`, default the shared orange photo).
fn photos(det: &ColourProposals) -> citrus_loc::Result<()> {
    let list =
        std::env::var("COLOUR_BENCH_PHOTOS").unwrap_or_else(|_| "../shared/data/orange/orchard_113749.jpg".into());
    for p in list.split(',').map(std::path::PathBuf::from).filter(|p| p.exists()) {
        let img = citrus_loc::image_io::load_rgb(&p)?;
        let labels = citrus_loc::detect::read_yolo_labels(&p.with_extension("txt"), img.width(), img.height())?;
        let d = det.detect(&img)?;
        let c = citrus_loc::detect::evaluate_image(&d, &labels, 0.5);
        println!("{}: {c:?} P {:.3} R {:.3} F1 {:.3}", p.display(), c.precision(), c.recall(), c.f1());
        if let Some(dir) = std::env::var_os("COLOUR_BENCH_DUMP") {
            citrus_loc::files::write_json(&std::path::Path::new(&dir).join("photo.json"), &d)?;
        }
    }
    Ok(())
}
