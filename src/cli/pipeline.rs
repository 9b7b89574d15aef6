//! `citrus-loc demo`, and the chain options it shares with `run` ([`super::run_common`]).

use crate::cli::detect::ModelArgs;
use crate::cli::print_json;
use citrus_loc::backend::Backend;
use citrus_loc::error::{Error, Result};
use citrus_loc::files::write_atomic;
use citrus_loc::locate::{DiameterMode, DzModel, LocateOptions, Q0Depth, SizeMode, WidthMode};
use citrus_loc::output::write_frame;
use citrus_loc::pipeline::{FrameInput, Pipeline, PipelineOptions};
use citrus_loc::restore::RestoreOptions;
use citrus_loc::synth::orchard::{BoxCounts, Conditions, OrchardConfig, OrchardScene, generate_orchard};
use citrus_loc::synth::{SceneConfig, generate};

/// Fruit with less than this share of their silhouette visible need not be found in the hard scenes.
const HARD_MIN_VISIBLE: f64 = 0.2;
use serde::Serialize;
use std::path::PathBuf;

/// Options of the chain shared by `run` and `demo`.
#[derive(Debug, clap::Args, serde::Serialize)]
pub struct ChainArgs {
    /// Backend of the GPU stages.
    #[arg(long, value_enum, default_value_t = Backend::Auto)]
    pub backend: Backend,
    /// d_z regression written by `citrus-loc fit-dz` (default: the paper's coefficients).
    #[arg(long)]
    pub dz_model: Option<PathBuf>,
    /// How d_x, d_y are measured: between the extreme pixels' outer edges (default) or centres.
    #[arg(long, value_enum, default_value_t = WidthMode::default())]
    pub width_mode: WidthMode,
    /// The paper's axis difference X_C - X_A (default), or the 3D chord |C - A|, exact off axis.
    #[arg(long, value_enum, default_value_t = DiameterMode::default())]
    pub diameter_mode: DiameterMode,
    /// How the size is measured: `fit` (default: an ellipse fitted to the silhouette, an ellipsoid to the
    /// depth; docs/localization.md) or `algorithm1` (the paper's extreme pixels and d_z regression).
    #[arg(long, value_enum, default_value_t = SizeMode::default())]
    pub size_mode: SizeMode,
    /// How Q0's depth (d and the centre) is read: `surface` (default: a surface fitted to the fruit's
    /// depths within 8 px of Q0) or `pixel` (Q0's pixel alone, as the paper).
    #[arg(long, value_enum, default_value_t = Q0Depth::default())]
    pub q0_depth: Q0Depth,
    /// Kriging neighbours per restored pixel.
    #[arg(long, default_value_t = 16)]
    pub k: usize,
}

impl ChainArgs {
    /// The pipeline options these arguments ask for.
    pub fn options(&self) -> Result<PipelineOptions> {
        let dz_model = match &self.dz_model {
            Some(p) => DzModel::load(p)?,
            None => DzModel::default(),
        };
        Ok(PipelineOptions {
            backend: self.backend,
            restore: RestoreOptions { k: self.k, ..Default::default() },
            locate: LocateOptions {
                width_mode: self.width_mode,
                diameter_mode: self.diameter_mode,
                dz_model,
                size_mode: self.size_mode,
                q0_depth: self.q0_depth,
            },
            ..Default::default()
        })
    }
}

/// `citrus-loc demo` arguments.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Output folder.
    #[arg(long, default_value = "citrus-demo")]
    pub out: PathBuf,
    /// Seed of the generated scene.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Number of fruit.
    #[arg(long, default_value_t = 8)]
    pub fruit: usize,
    /// The kind of scene: `easy` (separate, axis-aligned ellipsoids) or `hard` (clusters, tilts,
    /// bumps, leaf shadows, highlights, ZED-like depth: `synth::orchard`).
    #[arg(long, value_enum, default_value_t = SceneKind::Easy)]
    pub scene: SceneKind,
    /// With `--scene hard`: its conditions, `all`, `none` or a comma list of clusters, tilt, shape,
    /// shadows, highlights, zed_depth, distractors, camera (blur and JPEG; not in `all`: `all,camera`).
    #[arg(long, default_value = "all")]
    pub conditions: String,
    /// Options of the chain.
    #[command(flatten)]
    pub chain: ChainArgs,
    /// Detector options (without `--model`, the colour proposals are used).
    #[command(flatten)]
    pub model: ModelArgs,
    /// A drive-by of this many frames (16 fruit, 28 mm a frame) instead of one scene, tracked and
    /// scored against its true identities (docs/tracking.md).
    #[arg(long)]
    pub sequence: Option<usize>,
}

/// The demo's kinds of scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SceneKind {
    /// The easy generator's scene (`synth::generate`).
    Easy,
    /// A hard orchard scene (`synth::orchard`).
    Hard,
}

/// One fruit of the demo, matched to its ground truth.
#[derive(Debug, Serialize)]
pub struct DemoFruit {
    /// Truth index.
    pub truth: usize,
    /// Detection index.
    pub detection: usize,
    /// IoU of the boxes.
    pub iou: f64,
    /// |d - d_true|, mm (None where the distance was not found).
    pub distance_err_mm: Option<f64>,
    /// |d_x - d_x true|, mm.
    pub dx_err_mm: Option<f64>,
    /// |d_y - d_y true|, mm.
    pub dy_err_mm: Option<f64>,
    /// |d_z - d_z true|, mm.
    pub dz_err_mm: Option<f64>,
}

/// The demo's report.
#[derive(Debug, Serialize)]
pub struct DemoReport {
    /// Backend of the GPU stages.
    pub backend: String,
    /// Detector.
    pub detector: String,
    /// Fruit in the scene.
    pub truth_fruit: usize,
    /// Boxes detected.
    pub detections: usize,
    /// Matched pairs.
    pub matched: Vec<DemoFruit>,
    /// Mean absolute errors (d, d_x, d_y, d_z), mm.
    pub mae_mm: [Option<f64>; 4],
    /// How the sizes were measured.
    pub size_mode: SizeMode,
    /// The kind of scene.
    pub scene: SceneKind,
    /// A hard scene's conditions.
    pub conditions: Option<String>,
    /// A hard scene's boxes matched one to one at IoU 0.5 (fruit under a fifth visible need not be found).
    pub box_counts: Option<BoxCounts>,
    /// Time after detection, ms.
    pub ms_after_detection: f64,
    /// Output folder.
    pub out: String,
}

fn mean(v: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let v: Vec<f64> = v.flatten().collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Runs `demo`.
pub fn demo(a: &DemoArgs, json: bool) -> Result<()> {
    a.model.check()?;
    crate::cli::checks::check_k(a.chain.k)?;
    let (scene, hard) = demo_scene(a)?;
    crate::cli::create_out_dir(&a.out)?;
    scene.write_to_dir(&a.out, "scene")?;
    let pipe = Pipeline::new(a.chain.options()?)?;
    let mut det = a.model.detector()?;
    let dets = det.detect((&scene.rgb).into(), Some(scene.depth_mm.as_slice()), Some(&scene.camera))?;
    let box_counts = hard.as_ref().map(|h| h.score_boxes(&dets, 0.5, HARD_MIN_VISIBLE));
    let input =
        FrameInput { rgb: (&scene.rgb).into(), depth_mm: &scene.depth_mm, camera: &scene.camera, detections: &dets };
    let o = pipe.run_frame(&input)?;
    write_frame(&a.out, "scene", &input, &o)?;
    let matched = demo_matches(&scene, &o.record.fruits);
    let report = DemoReport {
        backend: o.record.segment_backend.to_string(),
        detector: det.name(),
        truth_fruit: scene.fruits.len(),
        detections: dets.len(),
        mae_mm: [
            mean(matched.iter().map(|m| m.distance_err_mm)),
            mean(matched.iter().map(|m| m.dx_err_mm)),
            mean(matched.iter().map(|m| m.dy_err_mm)),
            mean(matched.iter().map(|m| m.dz_err_mm)),
        ],
        matched,
        size_mode: a.chain.size_mode,
        scene: a.scene,
        conditions: hard.as_ref().map(|h| h.conditions.names()),
        box_counts,
        ms_after_detection: o.record.times.total_ms,
        out: a.out.display().to_string(),
    };
    let bytes = serde_json::to_vec_pretty(&report).map_err(|e| Error::invalid(e.to_string()))?;
    write_atomic(&a.out.join("demo.json"), &bytes)?;
    if json {
        return print_json(&report);
    }
    print_demo(a, &report, &o.record.restore_backend.to_string());
    Ok(())
}

/// The demo's scene: the easy generator's, or a hard one (with its extra truth).
fn demo_scene(a: &DemoArgs) -> Result<(citrus_loc::synth::Scene, Option<OrchardScene>)> {
    let conditions = Conditions::parse(&a.conditions)?;
    Ok(match a.scene {
        SceneKind::Easy => (generate(&SceneConfig { seed: a.seed, n_fruit: a.fruit, ..Default::default() })?, None),
        SceneKind::Hard => {
            let h =
                generate_orchard(&OrchardConfig { seed: a.seed, n_fruit: a.fruit, conditions, ..Default::default() })?;
            (h.scene.clone(), Some(h))
        }
    })
}

/// Greedy matching of the located fruit to the truth by IoU (at least 0.3), with their errors.
fn demo_matches(scene: &citrus_loc::synth::Scene, fruits: &[citrus_loc::pipeline::FruitRecord]) -> Vec<DemoFruit> {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (ti, t) in scene.fruits.iter().enumerate() {
        for (di, f) in fruits.iter().enumerate() {
            let v = citrus_loc::rect::iou(t.box_px.edges(), f.bbox.edges());
            if v >= 0.3 {
                pairs.push((v, ti, di));
            }
        }
    }
    pairs.sort_by(|x, y| y.0.total_cmp(&x.0));
    let (mut used_t, mut used_d) = (vec![false; scene.fruits.len()], vec![false; fruits.len()]);
    let mut matched = Vec::new();
    for (v, ti, di) in pairs {
        if used_t[ti] || used_d[di] {
            continue;
        }
        used_t[ti] = true;
        used_d[di] = true;
        let (t, l) = (&scene.fruits[ti], &fruits[di].location);
        matched.push(DemoFruit {
            truth: ti,
            detection: di,
            iou: v,
            distance_err_mm: l.distance_mm.map(|d| (d - t.distance_mm).abs()),
            dx_err_mm: l.dx_mm.map(|d| (d - t.diameters_mm[0]).abs()),
            dy_err_mm: l.dy_mm.map(|d| (d - t.diameters_mm[1]).abs()),
            dz_err_mm: l.dz_mm.map(|d| (d - t.diameters_mm[2]).abs()),
        });
    }
    matched.sort_by_key(|m| m.truth);
    matched
}

/// The demo's report as text.
fn print_demo(a: &DemoArgs, report: &DemoReport, restore_backend: &str) {
    let f = |v: Option<f64>| v.map(|x| format!("{x:6.2}")).unwrap_or("     -".into());
    let kind = report.conditions.as_ref().map_or("easy".to_string(), |c| format!("hard: {c}"));
    println!(
        "citrus-loc demo: synthetic 1920x1080 orchard frame ({kind}; seed {}), {} fruit",
        a.seed, report.truth_fruit
    );
    if let Some(c) = &report.box_counts {
        println!(
            "boxes at IoU 0.5: P {:.2} R {:.2} ({} TP, {} FP, {} FN)",
            c.precision(),
            c.recall(),
            c.tp,
            c.fp,
            c.fn_
        );
    }
    println!("backend: {} (restoration: {restore_backend}); detector: {}", report.backend, report.detector);
    println!(
        "{} boxes, {} matched to the truth; size mode {}",
        report.detections,
        report.matched.len(),
        match report.size_mode {
            SizeMode::Algorithm1 => "algorithm1 (the paper's; --size-mode fit fits the shape)",
            SizeMode::Fit => "fit (--size-mode algorithm1 for the paper's)",
        }
    );
    println!("fruit  IoU   |d err| |dx err| |dy err| |dz err|  (mm)");
    for m in &report.matched {
        println!(
            "{:5}  {:.2}  {}  {}  {}  {}",
            m.truth,
            m.iou,
            f(m.distance_err_mm),
            f(m.dx_err_mm),
            f(m.dy_err_mm),
            f(m.dz_err_mm)
        );
    }
    println!(
        "mean   ----  {}  {}  {}  {}   (the paper: 3.98, 2.75, 2.52, 2.11 mm)",
        f(report.mae_mm[0]),
        f(report.mae_mm[1]),
        f(report.mae_mm[2]),
        f(report.mae_mm[3])
    );
    println!("{:.1} ms after detection; outputs in {}", report.ms_after_detection, report.out);
}
