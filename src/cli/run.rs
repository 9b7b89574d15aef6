//! `citrus-loc fit-dz` and `eval locate` (`run` and `demo` are in [`super::pipeline`]).

use crate::cli::eval_compare::LocateErrors;
use citrus_loc::error::{Error, Result};
use citrus_loc::locate::{DzModel, fit_dz as fit_dz_model};
use citrus_loc::rect::PixelBox;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// `citrus-loc fit-dz` arguments.
#[derive(Debug, clap::Args)]
pub struct FitDzArgs {
    /// CSV of measured fruit: a header naming columns `dx`, `dy`, `dz` (or `dx_mm`, ...), values in mm.
    #[arg(long)]
    pub csv: PathBuf,
    /// Where to write the fitted model (JSON; `run --dz-model` reads it).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `citrus-loc eval locate` arguments.
#[derive(Debug, clap::Args)]
pub struct EvalLocateArgs {
    /// Folder of results: every `*.csv` in it with a row per fruit (`frame`, box `x0 y0 x1 y1`,
    /// `distance_mm`, `dx_mm`, `dy_mm`, `dz_mm`). Several folders (e.g. `run --size-mode algorithm1` and
    /// `--size-mode fit` on the same frames) are evaluated side by side.
    #[arg(long, num_args = 1.., required = true)]
    pub results: Vec<PathBuf>,
    /// Measured values: a CSV (or a folder of them) with `frame`, the box and `distance_mm`/`d_mm`,
    /// `dx_mm`, `dy_mm`, `dz_mm`; `citrus-loc demo` and the synthetic scenes write this format.
    #[arg(long)]
    pub truth: PathBuf,
    /// Least intersection over union of a result's box with a measured box to pair them.
    #[arg(long, default_value_t = 0.5)]
    pub min_iou: f64,
}

/// A small CSV table: header names (trimmed, lower case) and rows of cells; `#` lines and blank
/// lines are skipped.
#[derive(Debug, Clone)]
pub struct CsvTable {
    /// The file it came from.
    pub path: PathBuf,
    /// Column names, lower case.
    pub header: Vec<String>,
    /// `(line number, cells)` of every data row.
    pub rows: Vec<(usize, Vec<String>)>,
}

impl CsvTable {
    /// Reads a CSV file (RFC 4180, by the `csv` crate: quoted cells may hold commas, quotes and
    /// line breaks); cells are trimmed, `#` lines and blank lines are skipped.
    pub fn read(path: &Path) -> Result<Self> {
        let text = citrus_loc::files::read_capped_string(path, citrus_loc::files::MAX_TEXT_BYTES, "CSV")?;
        let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
        let mut r = csv::ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .comment(Some(b'#'))
            .trim(csv::Trim::All)
            .from_reader(text.as_bytes());
        let mut records = r.records().filter(|rec| rec.as_ref().map_or(true, |c| c.iter().any(|x| !x.is_empty())));
        let line_of = |rec: &csv::StringRecord| rec.position().map_or(0, |p| p.line() as usize);
        let bad = |e: csv::Error| Error::file(path, format!("not a readable CSV: {e}"));
        let head = records.next().ok_or_else(|| Error::file(path, "empty CSV (no header)"))?.map_err(bad)?;
        let header: Vec<String> = head.iter().map(|h| h.to_ascii_lowercase()).collect();
        let mut rows = Vec::new();
        for rec in records {
            let rec = rec.map_err(bad)?;
            if rec.len() != header.len() {
                return Err(Error::file(
                    path,
                    format!("line {}: {} cells, the header has {}", line_of(&rec), rec.len(), header.len()),
                ));
            }
            rows.push((line_of(&rec), rec.iter().map(str::to_string).collect()));
        }
        Ok(CsvTable { path: path.to_path_buf(), header, rows })
    }

    /// The index of the first column named like one of `names`.
    pub fn column(&self, names: &[&str]) -> Option<usize> {
        names.iter().find_map(|n| self.header.iter().position(|h| h == n))
    }

    /// Like [`column`](Self::column), an error naming the file when absent.
    pub fn require(&self, names: &[&str]) -> Result<usize> {
        self.column(names).ok_or_else(|| {
            Error::file(&self.path, format!("no column {} (header: {})", names.join(" or "), self.header.join(",")))
        })
    }

    /// The number in row `r`, column `c`; `None` for an empty cell (or `nan`/`null`), an error naming the
    /// file and line for anything else that is not a number.
    pub fn number(&self, r: usize, c: usize) -> Result<Option<f64>> {
        let (line, cells) = &self.rows[r];
        let s = cells[c].as_str();
        if s.is_empty() || s.eq_ignore_ascii_case("nan") || s.eq_ignore_ascii_case("null") {
            return Ok(None);
        }
        s.parse::<f64>().map(Some).map_err(|_| {
            Error::file(&self.path, format!("line {line}, column {}: '{s}' is not a number", self.header[c]))
        })
    }
}

/// Reads `(dx, dy, dz)` samples (mm) from a CSV with columns `dx`, `dy`, `dz` (or with `_mm`).
pub fn read_dz_samples(path: &Path) -> Result<Vec<(f64, f64, f64)>> {
    let t = CsvTable::read(path)?;
    let cx = t.require(&["dx", "dx_mm", "d_x"])?;
    let cy = t.require(&["dy", "dy_mm", "d_y"])?;
    let cz = t.require(&["dz", "dz_mm", "d_z"])?;
    let mut out = Vec::with_capacity(t.rows.len());
    for r in 0..t.rows.len() {
        let line = t.rows[r].0;
        let get = |c: usize| -> Result<f64> {
            let cell = t.rows[r].1[c].as_str();
            let col = &t.header[c];
            let v = t.number(r, c)?.ok_or_else(|| {
                let what =
                    if cell.is_empty() { "an empty cell".to_string() } else { format!("'{cell}' is not a number") };
                Error::file(path, format!("line {line}, column {col}: {what}; expected a diameter in mm"))
            })?;
            let range = citrus_loc::locate::DZ_FIT_RANGE_MM;
            if !range.contains(&v) {
                return Err(Error::file(
                    path,
                    format!("line {line}, column {col}: {cell} mm is outside {}..={} mm", range.start(), range.end()),
                ));
            }
            Ok(v)
        };
        out.push((get(cx)?, get(cy)?, get(cz)?));
    }
    Ok(out)
}

/// Runs `fit-dz`: fits the regression, prints β, RMSE and R², writes the model when `--out` is given.
pub fn fit_dz(a: &FitDzArgs, json: bool) -> Result<()> {
    let samples = read_dz_samples(&a.csv)?;
    let model = fit_dz_model(&samples).map_err(|e| Error::file(&a.csv, e.to_string()))?;
    if let Some(out) = &a.out {
        model.save(out)?;
    }
    if json {
        return crate::cli::print_json(&model);
    }
    let b = model.beta;
    println!(
        "fit d_z on {} fruit: d_z = {:.4} {:+.6} dx^2 {:+.6} dy^2 {:+.4} dx {:+.4} dy (mm)",
        samples.len(),
        b[0],
        b[1],
        b[2],
        b[3],
        b[4]
    );
    println!(
        "RMSE {:.2} mm, R^2 {}",
        model.rmse_mm.unwrap_or(f64::NAN),
        model.r2.map_or("undefined (all d_z equal)".into(), |r| format!("{r:.3}"))
    );
    let paper = DzModel::default();
    println!(
        "(the paper: RMSE {:.2} mm, R^2 {:.3} on {} fruit)",
        paper.rmse_mm.unwrap_or(0.0),
        paper.r2.unwrap_or(0.0),
        paper.n.unwrap_or(0)
    );
    if let Some(out) = &a.out {
        println!("model written to {}", out.display());
    }
    Ok(())
}

/// One fruit with a box and (possibly missing) d, d_x, d_y, d_z in mm.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FruitMeasure {
    /// Frame name (file stem), empty when the table has no `frame` column.
    pub frame: String,
    /// The box in frame pixels.
    pub box_px: PixelBox,
    /// `[d, d_x, d_y, d_z]` in mm; None where missing.
    pub values_mm: [Option<f64>; 4],
}

/// Reads fruit measures from a CSV table (results or truth).
pub fn read_measures(path: &Path) -> Result<Vec<FruitMeasure>> {
    let t = CsvTable::read(path)?;
    let frame = t.column(&["frame", "stem", "image"]);
    let b = [
        t.require(&["box_x0", "x0"])?,
        t.require(&["box_y0", "y0"])?,
        t.require(&["box_x1", "x1"])?,
        t.require(&["box_y1", "y1"])?,
    ];
    let v = [
        t.require(&["distance_mm", "d_mm", "d"])?,
        t.require(&["dx_mm", "dx", "d_x"])?,
        t.require(&["dy_mm", "dy", "d_y"])?,
        t.require(&["dz_mm", "dz", "d_z"])?,
    ];
    let mut out = Vec::new();
    for r in 0..t.rows.len() {
        let line = t.rows[r].0;
        let mut bx = [0.0; 4];
        for k in 0..4 {
            bx[k] =
                t.number(r, b[k])?.ok_or_else(|| Error::file(path, format!("line {line}: the box is incomplete")))?;
        }
        let mut vals = [None; 4];
        for k in 0..4 {
            vals[k] = t.number(r, v[k])?;
        }
        out.push(FruitMeasure {
            frame: frame.map(|c| t.rows[r].1[c].clone()).unwrap_or_default(),
            box_px: PixelBox::from_edges(bx[0] as f32, bx[1] as f32, bx[2] as f32, bx[3] as f32),
            values_mm: vals,
        });
    }
    Ok(out)
}

fn csv_files(path: &Path) -> Result<Vec<PathBuf>> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    let rd = std::fs::read_dir(path).map_err(|e| Error::io(path, e))?;
    let mut files: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|e| e.eq_ignore_ascii_case("csv")))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(Error::file(path, "no .csv file in this folder"));
    }
    Ok(files)
}

/// Pairs results with measured fruit (per frame, greedily by IoU, best first) and averages the errors.
pub fn locate_errors(results: &[FruitMeasure], truth: &[FruitMeasure], min_iou: f64) -> LocateErrors {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (ti, t) in truth.iter().enumerate() {
        for (ri, r) in results.iter().enumerate() {
            if r.frame == t.frame {
                let o = citrus_loc::rect::iou(r.box_px.edges(), t.box_px.edges());
                if o >= min_iou && o > 0.0 {
                    pairs.push((o, ti, ri));
                }
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let (mut t_used, mut r_used) = (vec![false; truth.len()], vec![false; results.len()]);
    let (mut sum_abs, mut sum, mut n) = ([0.0; 4], [0.0; 4], [0usize; 4]);
    let mut abs: [Vec<f64>; 4] = Default::default();
    let mut matched = 0;
    for (_, ti, ri) in pairs {
        if t_used[ti] || r_used[ri] {
            continue;
        }
        t_used[ti] = true;
        r_used[ri] = true;
        matched += 1;
        for k in 0..4 {
            if let (Some(a), Some(b)) = (results[ri].values_mm[k], truth[ti].values_mm[k]) {
                sum_abs[k] += (a - b).abs();
                abs[k].push((a - b).abs());
                sum[k] += a - b;
                n[k] += 1;
            }
        }
    }
    let mean = |s: [f64; 4]| std::array::from_fn(|k| (n[k] > 0).then(|| s[k] / n[k] as f64));
    let p95 = std::array::from_fn(|k| {
        let v = &mut abs[k];
        v.sort_by(f64::total_cmp);
        // The smallest value at or above 95% of the pairs.
        (!v.is_empty()).then(|| v[((0.95 * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1])
    });
    LocateErrors {
        n_truth: truth.len(),
        n_matched: matched,
        mae_mm: mean(sum_abs),
        bias_mm: mean(sum),
        p95_mm: p95,
        n_values: n,
    }
}

/// Runs `eval locate`.
pub fn eval_locate(a: &EvalLocateArgs, json: bool) -> Result<()> {
    if !(0.0..=1.0).contains(&a.min_iou) {
        return Err(Error::invalid(format!("--min-iou {} must lie in 0..1", a.min_iou)));
    }
    let mut truth = Vec::new();
    for f in csv_files(&a.truth)? {
        truth.extend(read_measures(&f)?);
    }
    let truth_files = csv_files(&a.truth)?;
    let mut all = Vec::with_capacity(a.results.len());
    for dir in &a.results {
        let mut results = Vec::new();
        for f in csv_files(dir)? {
            // A truth file inside the results folder is not a result.
            if truth_files.iter().any(|t| t == &f) {
                continue;
            }
            results.extend(read_measures(&f)?);
        }
        all.push(locate_errors(&results, &truth, a.min_iou));
    }
    if a.results.len() > 1 {
        return crate::cli::eval_compare::print_side_by_side(&a.results, &all, a.min_iou, json);
    }
    let e = &all[0];
    if json {
        return crate::cli::print_json(e);
    }
    println!("{} measured fruit, {} paired with a result (IoU >= {})", e.n_truth, e.n_matched, a.min_iou);
    let names = ["d", "d_x", "d_y", "d_z"];
    let paper = [3.98, 2.75, 2.52, 2.11];
    for k in 0..4 {
        match (e.mae_mm[k], e.bias_mm[k]) {
            (Some(m), Some(b)) => println!(
                "{:>4}: mean absolute error {m:.2} mm (bias {b:+.2} mm, 95th percentile {:.2} mm, {} fruit; the paper: {:.2} mm)",
                names[k],
                e.p95_mm[k].unwrap_or(f64::NAN),
                e.n_values[k],
                paper[k]
            ),
            _ => println!("{:>4}: no pair with both values", names[k]),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(frame: &str, x0: f32, d: f64) -> FruitMeasure {
        FruitMeasure {
            frame: frame.into(),
            box_px: PixelBox::from_edges(x0, 0.0, x0 + 10.0, 10.0),
            values_mm: [Some(d), Some(60.0), Some(61.0), None],
        }
    }

    #[test]
    fn errors_pair_by_frame_and_iou() {
        let truth = vec![m("a", 0.0, 500.0), m("a", 100.0, 700.0), m("b", 0.0, 900.0)];
        // Result 1 overlaps truth 0 (IoU 8/12 = 0.667), result 2 is in frame b at the same place.
        let mut r1 = m("a", 2.0, 504.0);
        r1.values_mm[1] = Some(58.0);
        let r2 = m("b", 0.0, 899.0);
        let far = m("a", 50.0, 1.0); // overlaps nothing
        let e = locate_errors(&[r1, r2, far], &truth, 0.5);
        assert_eq!((e.n_truth, e.n_matched), (3, 2));
        assert_eq!(e.mae_mm[0], Some(2.5));
        assert_eq!(e.bias_mm[0], Some(1.5));
        assert_eq!(e.mae_mm[1], Some(1.0));
        assert_eq!(e.mae_mm[3], None);
        assert_eq!(e.n_values, [2, 2, 2, 0]);
    }

    #[test]
    fn one_result_pairs_once() {
        let truth = vec![m("", 0.0, 500.0), m("", 1.0, 520.0)];
        let e = locate_errors(&[m("", 1.0, 521.0)], &truth, 0.5);
        assert_eq!(e.n_matched, 1);
        assert_eq!(e.mae_mm[0], Some(1.0));
    }
}
