//! Both size modes side by side on synthetic orchard scenes with exact truth: leaves over half the fruit,
//! one-sided light, fruit at about 0.4-1.5 m, 40% of each fruit's depth missing. The whole chain runs on
//! the CPU from the true boxes; per mode it prints the mean and 95th percentile of |error| of d_x, d_y,
//! d_z and d, the share of fruit found (a complete location), and the CPU time of the size step per fruit.
//!
//! `cargo run --release --example size_fit_bench -- [scenes] [first seed] [--occluded SHARE] [--missing
//! FRACTION]` (defaults: 24 scenes from seed 101, a leaf in front of half the fruit, 40% of the depth
//! missing; the tests use seeds 1..=5). With `--write DIR` it also writes the scenes (`DIR/scenes`) and both
//! modes' results (`DIR/algorithm1`, `DIR/fit`) for `citrus-loc eval locate`.
//!
//! `-- --hard [scenes] [first seed]` (defaults: 8 scenes from seed 501, 10 fruit each) runs the hard orchard
//! scenes ([`citrus_loc::synth::orchard`]) instead, one condition at a time and then all together: per
//! condition and mode the mean |error| over the fruit sized from the true visible boxes (fruit at least a
//! quarter visible), the refused fits, and how many of the fruit with an error over 5 mm the worst-scored
//! tenth (by `size_uncertainty_mm`) holds; with every condition on, the built-in colour proposals too
//! (their boxes matched one to one to the fruit at IoU 0.5). `SIZE_FIT_SETS="clusters,shadows;all"` runs
//! only those rows (with the colour proposals where a row is `all`); `SIZE_FIT_VERBOSE=1` prints each
//! fruit's errors on stderr.

use citrus_loc::Backend;
use citrus_loc::locate::{LocateInput, LocateOptions, SizeMode, locate_with};
use citrus_loc::pipeline::{FrameInput, Pipeline, PipelineOptions};
use citrus_loc::restore::depth_io::crop_plane;
use citrus_loc::size_fit::FitExtras;
use citrus_loc::synth::{SceneConfig, generate};
use std::path::PathBuf;
use std::time::Instant;

/// This thread's time on a CPU so far, s (Linux `schedstat`; wall time where it cannot be read): the
/// machine may be shared, and waiting for a core is not the fit's time.
fn cpu_time(wall0: Instant) -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse::<f64>().ok()))
        .map_or_else(|| wall0.elapsed().as_secs_f64(), |ns| ns * 1e-9)
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn p95(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    if s.is_empty() { f64::NAN } else { s[((0.95 * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1] }
}

fn main() -> citrus_loc::Result<()> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("--hard") {
        return hard::run(&args[1..]);
    }
    let write = args.iter().position(|a| a == "--write").map(|i| {
        let d = PathBuf::from(args.get(i + 1).cloned().unwrap_or_else(|| "size-fit-bench".into()));
        args.drain(i..(i + 2).min(args.len()));
        d
    });
    // `--occluded SHARE` and `--missing FRACTION` override the scene's leaf share (0.5) and missing depth (0.4).
    let mut knob = |name: &str| {
        args.iter().position(|a| a == name).map(|i| {
            let v: f64 = args.get(i + 1).and_then(|v| v.parse().ok()).unwrap_or(f64::NAN);
            args.drain(i..(i + 2).min(args.len()));
            v
        })
    };
    let occluded = knob("--occluded").unwrap_or(0.5);
    let missing = knob("--missing").unwrap_or(0.4);
    let n_scenes: u64 = args.first().and_then(|a| a.parse().ok()).unwrap_or(24);
    let seed0: u64 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(101);
    let wall0 = Instant::now();
    let verbose = std::env::var_os("SIZE_FIT_VERBOSE").is_some();
    let modes = [SizeMode::Algorithm1, SizeMode::Fit];
    let pipes: Vec<Pipeline> = modes
        .iter()
        .map(|&size_mode| {
            let locate = LocateOptions { size_mode, ..Default::default() };
            Pipeline::new(PipelineOptions { backend: Backend::Cpu, locate, ..Default::default() })
        })
        .collect::<citrus_loc::Result<_>>()?;
    // Per mode: |errors| of [dx, dy, dz, d], found, refused; time per fruit of the size step (s).
    let mut err = vec![vec![Vec::new(); 4]; 2];
    let (mut found, mut refused, mut t_size) = ([0usize; 2], [0usize; 2], [0.0f64; 2]);
    let (mut n_fruit, mut zmin, mut zmax) = (0usize, f64::MAX, 0.0f64);
    for seed in seed0..seed0 + n_scenes {
        let cfg = SceneConfig {
            seed,
            diameter_px: (60.0, 150.0),
            occluded_share: occluded,
            missing_fraction: missing,
            ..Default::default()
        };
        let s = generate(&cfg)?;
        let dets = s.truth_detections();
        let input = FrameInput { rgb: (&s.rgb).into(), depth_mm: &s.depth_mm, camera: &s.camera, detections: &dets };
        if let Some(dir) = &write {
            s.write_to_dir(&dir.join("scenes"), &format!("s{seed}"))?;
        }
        for (mi, pipe) in pipes.iter().enumerate() {
            let out = pipe.run_frame(&input)?;
            if let Some(dir) = &write {
                let name = if mi == 0 { "algorithm1" } else { "fit" };
                citrus_loc::output::write_frame(&dir.join(name), &format!("s{seed}"), &input, &out)?;
            }
            for ((f, b), r) in out.record.fruits.iter().zip(&out.segments).zip(&out.restored) {
                let t = &s.fruits[f.index];
                let l = &f.location;
                if l.flags.contains(&citrus_loc::locate::LocateFlag::SizeFitRefused) {
                    refused[mi] += 1;
                }
                if let (true, Some(dx), Some(dy), Some(dz), Some(d)) =
                    (l.is_complete(), l.dx_mm, l.dy_mm, l.dz_mm, l.distance_mm)
                {
                    found[mi] += 1;
                    let e = [dx - t.diameters_mm[0], dy - t.diameters_mm[1], dz - t.diameters_mm[2], d - t.distance_mm];
                    for k in 0..4 {
                        err[mi][k].push(e[k].abs());
                    }
                    if verbose && mi == 1 {
                        eprintln!(
                            "seed {seed} fruit {}: err dx {:+.2} dy {:+.2} dz {:+.2} | vis {:.2} occ {:?} rms {:?} dz {:?} z {:.0} off {:.0}px",
                            f.index,
                            e[0],
                            e[1],
                            e[2],
                            t.visible_fraction,
                            l.occluded_share,
                            l.fit_rms_px,
                            l.dz_source,
                            t.centre_mm[2],
                            (t.box_px.x as f64 + t.box_px.w as f64 / 2.0) - s.camera.cx_px
                        );
                    }
                }
                // Time of the size step alone on the same inputs (Algorithm 1, or Algorithm 1 + the fit).
                let crop = crop_plane(&s.depth_mm, s.camera.width, &b.crop);
                let raw_crcb = citrus_loc::segment::crcb::crcb_of_crop(&s.rgb, b.crop);
                let extras = FitExtras {
                    region: &b.region,
                    crcb: &b.crcb,
                    otsu_t: b.t,
                    raw_depth_mm: &crop,
                    others: b.others.as_ref(),
                    raw_crcb: Some(&raw_crcb),
                };
                let box_px = f.bbox;
                let li = LocateInput { hull: &b.hull_mask, crop: b.crop, depth_mm: &r.depth_mm, box_px };
                let opts = LocateOptions { size_mode: modes[mi], ..Default::default() };
                let reps = 20;
                let t0 = cpu_time(wall0);
                for _ in 0..reps {
                    std::hint::black_box(locate_with(&li, Some(&extras), &s.camera, &opts)?);
                }
                t_size[mi] += (cpu_time(wall0) - t0) / reps as f64;
                if mi == 0 {
                    n_fruit += 1;
                    zmin = zmin.min(t.centre_mm[2]);
                    zmax = zmax.max(t.centre_mm[2]);
                }
            }
        }
    }
    println!(
        "{n_scenes} scenes (seeds {seed0}..={}), {n_fruit} fruit at {:.2}-{:.2} m, a leaf in front of {:.0}% of them, \
         {:.0}% of each fruit's depth missing",
        seed0 + n_scenes - 1,
        zmin / 1e3,
        zmax / 1e3,
        100.0 * occluded,
        100.0 * missing
    );
    println!();
    println!(
        "| mode | d_x mean | d_x p95 | d_y mean | d_y p95 | d_z mean | d_z p95 | d mean | d p95 | found | refused | ms/fruit |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for mi in 0..2 {
        let e = &err[mi];
        println!(
            "| {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {}/{} ({:.0}%) | {} | {:.3} |",
            if mi == 0 { "algorithm1" } else { "fit" },
            mean(&e[0]),
            p95(&e[0]),
            mean(&e[1]),
            p95(&e[1]),
            mean(&e[2]),
            p95(&e[2]),
            mean(&e[3]),
            p95(&e[3]),
            found[mi],
            n_fruit,
            100.0 * found[mi] as f64 / n_fruit.max(1) as f64,
            refused[mi],
            1e3 * t_size[mi] / n_fruit.max(1) as f64
        );
    }
    println!();
    println!(
        "errors in mm (|located - true|); ms/fruit: the size step (Algorithm 1, or Algorithm 1 + fit) on one core (CPU time); \
         the fit alone: {:.3} ms/fruit",
        1e3 * (t_size[1] - t_size[0]) / n_fruit.max(1) as f64
    );
    Ok(())
}

/// The hard orchard scenes, per condition (`--hard`).
mod hard {
    use citrus_loc::Backend;
    use citrus_loc::detect::{ColourOptions, ColourProposals, Detection, FruitDetector};
    use citrus_loc::locate::{LocateOptions, Location, SizeMode};
    use citrus_loc::pipeline::{FrameInput, Pipeline, PipelineOptions};
    use citrus_loc::synth::orchard::{Conditions, OrchardScene, hard_scene};

    /// Fruit less visible than this are not sized from true boxes (a detector cannot be asked for them).
    const MIN_VISIBLE: f64 = 0.25;

    /// Per fruit sized: |error| of d_x, d_y, d_z, d (mm) and the uncertainty figure; fruit asked for; refusals.
    #[derive(Default)]
    struct Stats {
        fruit: Vec<([f64; 4], f64)>,
        asked: usize,
        refused: usize,
    }

    impl Stats {
        fn mean(&self, k: usize) -> f64 {
            self.fruit.iter().map(|f| f.0[k]).sum::<f64>() / self.fruit.len().max(1) as f64
        }

        /// Of the fruit with an error over 5 mm in d_x, d_y or d_z: (held by the worst-scored tenth, all).
        pub(super) fn ranked(&self) -> (usize, usize) {
            let bad = |e: &[f64; 4]| e[..3].iter().any(|&v| v > 5.0);
            let mut by = self.fruit.clone();
            by.sort_by(|a, b| b.1.total_cmp(&a.1));
            let tenth = by.len().div_ceil(10);
            (by[..tenth].iter().filter(|f| bad(&f.0)).count(), by.iter().filter(|f| bad(&f.0)).count())
        }
    }

    /// The boxes given to the chain and the fruit each is for: the true visible boxes, or the colour
    /// proposals matched greedily one to one by IoU (the larger of the full and the visible box's) ≥ 0.5.
    fn boxes(
        s: &OrchardScene,
        colour: Option<&mut ColourProposals>,
    ) -> citrus_loc::Result<(Vec<Detection>, Vec<usize>)> {
        let fruits = &s.scene.fruits;
        let Some(det) = colour else {
            let keep = (0..fruits.len()).filter(|&i| fruits[i].visible_fraction >= MIN_VISIBLE);
            let (mut d, mut t) = (Vec::new(), Vec::new());
            for i in keep.filter(|&i| s.extra[i].visible_box_px.is_some()) {
                let bbox = s.extra[i].visible_box_px.unwrap_or(fruits[i].box_px);
                d.push(Detection { bbox, score: 1.0, class_id: 0, class_name: None });
                t.push(i);
            }
            return Ok((d, t));
        };
        let dets = det.detect_boxes((&s.scene.rgb).into(), Some(&s.scene.depth_mm), Some(&s.scene.camera))?;
        let mut pairs = Vec::new();
        for (ti, (f, e)) in fruits.iter().zip(&s.extra).enumerate() {
            for (di, d) in dets.iter().enumerate() {
                let full = citrus_loc::rect::iou(f.box_px.edges(), d.bbox.edges());
                let vis = e.visible_box_px.map_or(0.0, |v| citrus_loc::rect::iou(v.edges(), d.bbox.edges()));
                if full.max(vis) >= 0.5 {
                    pairs.push((full.max(vis), ti, di));
                }
            }
        }
        pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
        let (mut ut, mut ud) = (vec![false; fruits.len()], vec![false; dets.len()]);
        let (mut d, mut t) = (Vec::new(), Vec::new());
        for (_, ti, di) in pairs {
            if !ut[ti] && !ud[di] {
                (ut[ti], ud[di]) = (true, true);
                d.push(dets[di].clone());
                t.push(ti);
            }
        }
        Ok((d, t))
    }

    fn stats(
        pipe: &Pipeline,
        scenes: &[OrchardScene],
        mut colour: Option<&mut ColourProposals>,
    ) -> citrus_loc::Result<Stats> {
        let mut st = Stats::default();
        for (si, s) in scenes.iter().enumerate() {
            let (dets, truth) = boxes(s, colour.as_deref_mut())?;
            let sc = &s.scene;
            let input =
                FrameInput { rgb: (&sc.rgb).into(), depth_mm: &sc.depth_mm, camera: &sc.camera, detections: &dets };
            let out = pipe.run_frame(&input)?;
            st.asked += dets.len();
            for f in &out.record.fruits {
                let (t, l): (_, &Location) = (&sc.fruits[truth[f.index]], &f.location);
                st.refused += l.fit_refused.is_some() as usize;
                if let (Some(r), true) = (l.fit_refused, std::env::var_os("SIZE_FIT_VERBOSE").is_some()) {
                    eprintln!(
                        "refused {r:?}: occluded {:?}, visible {:.2}, tilt {:.0}",
                        l.occluded_share, t.visible_fraction, s.extra[truth[f.index]].tilt_deg
                    );
                }
                if let (true, Some(dx), Some(dy), Some(dz), Some(d), Some(u)) =
                    (l.is_complete(), l.dx_mm, l.dy_mm, l.dz_mm, l.distance_mm, l.size_uncertainty_mm)
                {
                    let e = [dx - t.diameters_mm[0], dy - t.diameters_mm[1], dz - t.diameters_mm[2], d - t.distance_mm];
                    if std::env::var_os("SIZE_FIT_VERBOSE").is_some() {
                        let x = &s.extra[truth[f.index]];
                        eprintln!(
                            "fruit {:?} scene {si} {}: err {:+.1} {:+.1} {:+.1} d {:+.1} vis {:.2} tilt {:.0} cluster {:?} refused {:?} occ {:?} u {u:.1} ell {} truth r {:.1} {:.1} dzs {:?} tz {:.0} reg {:+.1} flags {:?}",
                            s.conditions == Conditions::all(),
                            truth[f.index],
                            e[0],
                            e[1],
                            e[2],
                            e[3],
                            t.visible_fraction,
                            x.tilt_deg,
                            x.cluster,
                            l.fit_refused,
                            l.occluded_share.map(|o| (o * 100.0).round()),
                            l.ellipse_px.map_or("-".into(), |e| format!(
                                "{:.1} {:.1} {:.0}",
                                e.semi_axes_px[0],
                                e.semi_axes_px[1],
                                e.angle_rad.to_degrees()
                            )),
                            sc.camera.fx_px * t.diameters_mm[0] / 2.0 / t.centre_mm[2],
                            sc.camera.fy_px * t.diameters_mm[1] / 2.0 / t.centre_mm[2],
                            l.dz_source,
                            t.centre_mm[2],
                            citrus_loc::dz_model::DzModel::default().dz_mm(dx, dy) - t.diameters_mm[2],
                            l.flags,
                        );
                    }
                    st.fruit.push((e.map(f64::abs), u));
                }
            }
        }
        Ok(st)
    }

    fn row(cond: &str, boxes: &str, mode: &str, st: &Stats) {
        let (held, bad) = st.ranked();
        println!(
            "| {cond} | {boxes} | {mode} | {:.2} | {:.2} | {:.2} | {:.2} | {}/{} | {} | {held}/{bad} |",
            st.mean(0),
            st.mean(1),
            st.mean(2),
            st.mean(3),
            st.fruit.len(),
            st.asked,
            st.refused
        );
    }

    pub(super) fn run(args: &[String]) -> citrus_loc::Result<()> {
        let n: u64 = args.first().and_then(|a| a.parse().ok()).unwrap_or(8);
        let seed0: u64 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(501);
        let modes = [(SizeMode::Algorithm1, "algorithm1"), (SizeMode::Fit, "fit")];
        let pipes: Vec<Pipeline> = modes
            .iter()
            .map(|&(size_mode, _)| {
                let locate = LocateOptions { size_mode, ..Default::default() };
                Pipeline::new(PipelineOptions { backend: Backend::Cpu, locate, ..Default::default() })
            })
            .collect::<citrus_loc::Result<_>>()?;
        let mut conds = vec![("none".to_string(), Conditions::none())];
        for name in Conditions::NAMES {
            conds.push((name.to_string(), Conditions::only(name)?));
        }
        conds.push(("all".into(), Conditions::all()));
        // `SIZE_FIT_SETS="clusters,shadows;all"`: only these rows (each a `Conditions::parse` list).
        if let Ok(list) = std::env::var("SIZE_FIT_SETS") {
            conds = list
                .split(';')
                .map(|l| Ok((l.to_string(), Conditions::parse(l)?)))
                .collect::<citrus_loc::Result<_>>()?;
        }
        println!(
            "{n} hard scenes per condition (seeds {seed0}..={}), true boxes: the visible box of each fruit at least {:.0}% visible",
            seed0 + n - 1,
            100.0 * MIN_VISIBLE
        );
        println!();
        println!("| condition | boxes | mode | d_x | d_y | d_z | d | sized | fit refused | >5 mm in worst tenth |");
        println!("|---|---|---|---|---|---|---|---|---|---|");
        let mut colour = ColourProposals::new(ColourOptions::default());
        for (name, c) in &conds {
            let scenes: Vec<OrchardScene> =
                (seed0..seed0 + n).map(|s| hard_scene(s, *c)).collect::<citrus_loc::Result<_>>()?;
            for (pipe, (_, mode)) in pipes.iter().zip(&modes) {
                row(name, "true", mode, &stats(pipe, &scenes, None)?);
            }
            // Every condition of `all` on (`all`, `all,camera`): the colour proposals as well.
            if (Conditions { camera: false, ..*c }) == Conditions::all() {
                for (pipe, (_, mode)) in pipes.iter().zip(&modes) {
                    row(name, "colour proposals", mode, &stats(pipe, &scenes, Some(&mut colour))?);
                }
            }
        }
        println!();
        println!(
            "mean |error| in mm over the fruit sized; the last column: fruit with a d_x, d_y or d_z error over 5 mm among the tenth with the largest size_uncertainty_mm / all of them"
        );
        Ok(())
    }
}
