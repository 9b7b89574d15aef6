//! `citrus-loc eval locate` with several results folders: their errors side by side (e.g. the two size
//! modes run on the same frames).

use citrus_loc::error::Result;
use serde::Serialize;
use std::path::PathBuf;

/// Errors of located fruit against measured ones.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LocateErrors {
    /// Measured fruit.
    pub n_truth: usize,
    /// Measured fruit paired with a result (IoU at least the threshold, each result used once).
    pub n_matched: usize,
    /// Mean absolute errors `[d, d_x, d_y, d_z]`, mm, over the pairs where both values exist.
    pub mae_mm: [Option<f64>; 4],
    /// Mean signed errors (result - truth) `[d, d_x, d_y, d_z]`, mm.
    pub bias_mm: [Option<f64>; 4],
    /// 95th percentiles of the absolute errors `[d, d_x, d_y, d_z]`, mm.
    pub p95_mm: [Option<f64>; 4],
    /// How many pairs entered each mean `[d, d_x, d_y, d_z]` (a flagged result has missing values).
    pub n_values: [usize; 4],
}

/// The errors of one results folder.
#[derive(Debug, Serialize)]
pub struct NamedErrors<'a> {
    /// The results folder.
    pub results: String,
    /// Its errors against the truth.
    pub errors: &'a LocateErrors,
}

/// Prints one column per results folder: found, then mean and 95th percentile of |error| of d_x, d_y,
/// d_z and d (mm); with `json`, an array of [`NamedErrors`].
pub fn print_side_by_side(dirs: &[PathBuf], errs: &[LocateErrors], min_iou: f64, json: bool) -> Result<()> {
    if json {
        let v: Vec<NamedErrors> =
            dirs.iter().zip(errs).map(|(d, e)| NamedErrors { results: d.display().to_string(), errors: e }).collect();
        return crate::cli::print_json(&v);
    }
    let cell = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.2}"));
    let n_truth = errs.first().map_or(0, |e| e.n_truth);
    println!("{n_truth} measured fruit; pairs need IoU >= {min_iou}; |error| in mm: mean / 95th percentile");
    let mut head = format!("{:<10}", "");
    for d in dirs {
        let name = d.file_name().map_or_else(|| d.display().to_string(), |n| n.to_string_lossy().into_owned());
        head.push_str(&format!(" | {name:>20}"));
    }
    println!("{head}");
    let mut row = format!("{:<10}", "paired");
    for e in errs {
        row.push_str(&format!(" | {:>20}", format!("{}/{}", e.n_matched, e.n_truth)));
    }
    println!("{row}");
    // Sizes first, as the size modes differ there; the LocateErrors order is [d, d_x, d_y, d_z].
    for (k, name) in [(1, "d_x"), (2, "d_y"), (3, "d_z"), (0, "d")] {
        let mut row = format!("{name:<10}");
        for e in errs {
            let v = format!("{} / {} ({})", cell(e.mae_mm[k]), cell(e.p95_mm[k]), e.n_values[k]);
            row.push_str(&format!(" | {v:>20}"));
        }
        println!("{row}");
    }
    Ok(())
}
