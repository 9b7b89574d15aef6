//! `citrus-loc restore` (restore the depth inside a region) and `citrus-loc eval restore` (the
//! paper's restoration experiment on one depth map, or on built-in synthetic fruit).

use citrus_loc::backend::Backend;
use citrus_loc::error::{Error, Result};
use citrus_loc::restore::depth_io::{
    DepthReadOptions, DepthUnits, ValidRange, read_depth, write_depth_png_u16, write_npy_f32,
};
use citrus_loc::restore::experiment::{SyntheticOptions, find_valid_windows, run_experiment, synthetic_fruits};
use citrus_loc::restore::variogram::{ModelKind, Variogram};
use citrus_loc::restore::{BoxDepth, Method, RestoreOptions, VariogramChoice, restore_batch};
use serde::Serialize;
use std::path::PathBuf;

/// Variogram choice on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum VariogramArg {
    /// Fit all five families, keep the best R².
    Best,
    /// Spherical.
    Spherical,
    /// Exponential.
    Exponential,
    /// Gaussian.
    Gaussian,
    /// Linear.
    Linear,
    /// Power.
    Power,
}

/// Options shared by `restore` and `eval restore`.
#[derive(Debug, Clone, clap::Args)]
pub struct KrigingArgs {
    /// Neighbours per target (kriging, IDW).
    #[arg(long, default_value_t = 16)]
    pub k: usize,
    /// Search radius in px (targets with no valid pixel that near stay missing).
    #[arg(long)]
    pub radius_px: Option<f64>,
    /// Valid depth farther than this from the region's median is treated as missing (mm).
    #[arg(long, default_value_t = 60.0)]
    pub outlier_mm: f32,
    /// Keep all valid depth (no outlier rejection).
    #[arg(long)]
    pub no_outlier_rejection: bool,
    /// Variogram model to fit (or the family of --variogram-params).
    #[arg(long, value_enum, default_value_t = VariogramArg::Spherical)]
    pub variogram: VariogramArg,
    /// Fixed variogram parameters in PyKrige order, comma-separated (psill,range,nugget;
    /// slope,nugget; scale,exponent,nugget), mm² and px: no fit.
    #[arg(long, value_delimiter = ',')]
    pub variogram_params: Option<Vec<f64>>,
    /// Backend of kriging.
    #[arg(long, value_enum, default_value_t = Backend::Auto)]
    pub backend: Backend,
}

/// Options of reading the depth file.
#[derive(Debug, Clone, clap::Args)]
pub struct DepthArgs {
    /// Units of the depth file's values.
    #[arg(long, value_enum, default_value_t = DepthUnits::Mm)]
    pub depth_units: DepthUnits,
    /// Factor applied to raw values before the unit conversion.
    #[arg(long, default_value_t = 1.0)]
    pub depth_scale: f64,
    /// Smallest valid depth, exclusive (mm).
    #[arg(long, default_value_t = 0.0)]
    pub min_depth_mm: f32,
    /// Largest valid depth, exclusive (mm).
    #[arg(long, default_value_t = f32::INFINITY)]
    pub max_depth_mm: f32,
}

impl DepthArgs {
    fn read_options(&self) -> DepthReadOptions {
        DepthReadOptions {
            units: self.depth_units,
            scale: self.depth_scale,
            valid_range: ValidRange { min_mm: self.min_depth_mm, max_mm: self.max_depth_mm },
        }
    }
}

impl KrigingArgs {
    fn options(&self, method: Method, valid_range: ValidRange) -> Result<RestoreOptions> {
        let variogram = match (&self.variogram_params, self.variogram) {
            (Some(_), VariogramArg::Best) => {
                return Err(Error::invalid("--variogram-params needs a model family (--variogram spherical|...)"));
            }
            (Some(p), v) => VariogramChoice::Fixed(Variogram::from_params(kind_of(v), p)?),
            (None, VariogramArg::Best) => VariogramChoice::Best(ModelKind::ALL.to_vec()),
            (None, v) => VariogramChoice::Fit(kind_of(v)),
        };
        let o = RestoreOptions {
            method,
            k: self.k,
            radius_px: self.radius_px,
            outlier_mm: if self.no_outlier_rejection { None } else { Some(self.outlier_mm) },
            valid_range,
            variogram,
            backend: self.backend,
            ..Default::default()
        };
        o.check()?;
        Ok(o)
    }
}

fn kind_of(v: VariogramArg) -> ModelKind {
    match v {
        VariogramArg::Spherical | VariogramArg::Best => ModelKind::Spherical,
        VariogramArg::Exponential => ModelKind::Exponential,
        VariogramArg::Gaussian => ModelKind::Gaussian,
        VariogramArg::Linear => ModelKind::Linear,
        VariogramArg::Power => ModelKind::Power,
    }
}

/// `citrus-loc restore` arguments.
#[derive(Debug, clap::Args)]
pub struct RestoreArgs {
    /// Depth map: 16-bit PNG (mm), f32 TIFF or .npy (f32/f64/u16).
    #[arg(long)]
    pub depth: PathBuf,
    /// The region to fill (I_C), a mask of the depth map's size (non-zero = in).
    #[arg(long)]
    pub region: PathBuf,
    /// The region whose depth may be used (I_O); default: the region itself.
    #[arg(long)]
    pub observed: Option<PathBuf>,
    /// The RGB frame, only to check that the depth map has its size.
    #[arg(long)]
    pub rgb: Option<PathBuf>,
    /// Restoration method.
    #[arg(long, value_enum, default_value_t = Method::Kriging)]
    pub method: Method,
    #[command(flatten)]
    /// Kriging options.
    pub kriging: KrigingArgs,
    #[command(flatten)]
    /// Depth file options.
    pub depth_opts: DepthArgs,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Serialize)]
struct RestoreSummary<'a> {
    depth: String,
    width: u32,
    height: u32,
    method: &'a str,
    backend: String,
    k: usize,
    median_mm: Option<f32>,
    no_depth: bool,
    counts: citrus_loc::restore::RestoreCounts,
    variogram: Option<&'a citrus_loc::restore::variogram::VariogramFit>,
    outputs: Vec<String>,
}

/// The region mask and the observed mask (the region when not given), each the depth map's size.
fn masks(a: &RestoreArgs, size: (u32, u32)) -> Result<(image::GrayImage, image::GrayImage)> {
    let region = citrus_loc::image_io::load_mask(&a.region)?;
    let observed = match &a.observed {
        Some(p) => citrus_loc::image_io::load_mask(p)?,
        None => region.clone(),
    };
    for (p, m) in [(&a.region, &region), (a.observed.as_ref().unwrap_or(&a.region), &observed)] {
        if m.dimensions() != size {
            return Err(Error::file(
                p,
                format!("mask is {}x{} but the depth map is {}x{}", m.width(), m.height(), size.0, size.1),
            ));
        }
    }
    Ok((region, observed))
}

/// Writes the restored depth (NPY and PNG), the variance and the flags into `out`; their paths.
fn write_outputs(out: &std::path::Path, r: &citrus_loc::restore::RestoredBox) -> Result<Vec<String>> {
    crate::cli::create_out_dir(out)?;
    let mut outputs = Vec::new();
    let p = out.join("restored_depth_mm.npy");
    write_npy_f32(&p, r.width, r.height, &r.depth_mm)?;
    outputs.push(p.display().to_string());
    let p = out.join("restored_depth_mm.png");
    write_depth_png_u16(&p, r.width, r.height, &r.depth_mm)?;
    outputs.push(p.display().to_string());
    if let Some(v) = &r.variance_mm2 {
        let p = out.join("variance_mm2.npy");
        write_npy_f32(&p, r.width, r.height, v)?;
        outputs.push(p.display().to_string());
    }
    let flags =
        image::GrayImage::from_raw(r.width, r.height, r.flags.clone()).ok_or_else(|| Error::invalid("flags size"))?;
    let p = out.join("flags.png");
    citrus_loc::image_io::save_gray_png(&p, &flags)?;
    outputs.push(p.display().to_string());
    Ok(outputs)
}

/// Runs `restore`: reads the depth and the masks, restores, writes the outputs and the summary.
pub fn restore(a: &RestoreArgs, json: bool) -> Result<()> {
    let ro = a.depth_opts.read_options();
    let map = read_depth(&a.depth, &ro)?;
    let opts = a.kriging.options(a.method, ro.valid_range)?;
    if let Some(rgb) = &a.rgb {
        let img = citrus_loc::image_io::load_rgb(rgb)?;
        citrus_loc::restore::depth_io::check_same_size((map.width, map.height), (img.width(), img.height()))?;
    }
    let (region, observed) = masks(a, (map.width, map.height))?;
    let b = BoxDepth {
        width: map.width,
        height: map.height,
        depth_mm: &map.depth_mm,
        observed: &observed,
        region: &region,
    };
    let (mut out, used) = restore_batch(&[b], &opts)?;
    let r = out.remove(0);
    let outputs = write_outputs(&a.out, &r)?;
    let summary = RestoreSummary {
        depth: a.depth.display().to_string(),
        width: r.width,
        height: r.height,
        method: r.method.name(),
        backend: used.to_string(),
        k: opts.k,
        median_mm: r.median_mm.is_finite().then_some(r.median_mm),
        no_depth: r.no_depth,
        counts: r.counts,
        variogram: r.variogram.as_ref(),
        outputs,
    };
    let p = a.out.join("summary.json");
    citrus_loc::files::write_json(&p, &summary)?;
    if json {
        crate::cli::print_json(&summary)?;
    } else {
        let c = &r.counts;
        println!(
            "{}: {} of {} target px restored by {} on {} ({} without neighbours, {} regularised){}",
            a.depth.display(),
            c.restored_px,
            c.target_px,
            r.method.name(),
            used,
            c.no_neighbour_px,
            c.regularised_px,
            if r.no_depth { "; NO valid depth in the region" } else { "" }
        );
        if let Some(f) = &r.variogram {
            println!(
                "variogram {:?} R² {}{}",
                f.variogram,
                f.r2.map(|v| format!("{v:.3}")).unwrap_or_else(|| "-".into()),
                f.fallback.as_ref().map(|s| format!(" ({s})")).unwrap_or_default()
            );
        }
        println!("wrote {}", a.out.display());
    }
    Ok(())
}

/// `citrus-loc eval restore` arguments.
#[derive(Debug, clap::Args)]
pub struct EvalRestoreArgs {
    /// A depth map whose fully valid windows are used; without it, built-in synthetic fruit.
    #[arg(long)]
    pub depth: Option<PathBuf>,
    /// Window size in px (real depth).
    #[arg(long, default_value_t = 48)]
    pub window: u32,
    /// Most windows used (real depth).
    #[arg(long, default_value_t = 24)]
    pub max_windows: usize,
    /// Windows whose depth spans more than this are skipped (mm; real depth).
    #[arg(long, default_value_t = 120.0)]
    pub max_spread_mm: f32,
    /// Number of synthetic fruit (without --depth).
    #[arg(long, default_value_t = 8)]
    pub synthetic_count: usize,
    /// Sensor noise of the synthetic fruit (mm).
    #[arg(long, default_value_t = 1.5)]
    pub noise_mm: f64,
    /// Methods compared (default: all).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub methods: Option<Vec<Method>>,
    #[command(flatten)]
    /// Kriging options.
    pub kriging: KrigingArgs,
    #[command(flatten)]
    /// Depth file options.
    pub depth_opts: DepthArgs,
    /// Output folder (experiment.json, experiment.md).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `eval restore`.
pub fn eval_restore(a: &EvalRestoreArgs, json: bool) -> Result<()> {
    let ro = a.depth_opts.read_options();
    let opts = a.kriging.options(Method::Kriging, ro.valid_range)?;
    let (source, cases) = match &a.depth {
        Some(p) => {
            let map = read_depth(p, &ro)?;
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            (p.display().to_string(), find_valid_windows(&map, &name, a.window, a.max_windows, a.max_spread_mm))
        }
        None => {
            let so = SyntheticOptions { count: a.synthetic_count, noise_mm: a.noise_mm, ..Default::default() };
            ("synthetic".to_string(), synthetic_fruits(&so))
        }
    };
    if cases.is_empty() {
        return Err(Error::invalid(format!(
            "{source}: no fully valid {w}x{w} window with depth spread ≤ {} mm",
            a.max_spread_mm,
            w = a.window
        )));
    }
    let methods = a.methods.clone().unwrap_or_else(|| Method::ALL.to_vec());
    let table = run_experiment(&cases, &methods, &opts)?;
    crate::cli::create_out_dir(&a.out)?;
    #[derive(Serialize)]
    struct Doc<'a> {
        source: &'a str,
        regions: Vec<&'a str>,
        k: usize,
        table: &'a citrus_loc::restore::experiment::ExperimentTable,
    }
    let doc =
        Doc { source: &source, regions: cases.iter().map(|c| c.name.as_str()).collect(), k: opts.k, table: &table };
    citrus_loc::files::write_json(&a.out.join("experiment.json"), &doc)?;
    let md = format!(
        "Restoration experiment on {source}: {} regions, k = {}, kriging on {}; MAE in mm (mean relative error)\n\n{}",
        table.cases,
        opts.k,
        table.backend,
        table.to_markdown()
    );
    citrus_loc::files::write_atomic(&a.out.join("experiment.md"), md.as_bytes())?;
    if json {
        crate::cli::print_json(&doc)?;
    } else {
        println!("{md}");
    }
    Ok(())
}
