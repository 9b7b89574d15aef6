//! The depth's units checked against the scene on each frame of `run` (files and bags), with the
//! flag that would fix them; the check itself is [`citrus_loc::restore::depth_io::check_depth_scale`].

use citrus_loc::detect::Detection;
use citrus_loc::error::{Error, Result};
use citrus_loc::restore::depth_io::{DepthUnits, check_depth_scale};

/// The depth flags of a run: how raw values became mm, and what to do with odd depth.
#[derive(Debug, Clone, Copy)]
pub struct DepthFlags {
    /// `--depth-units`, when given.
    pub units: Option<DepthUnits>,
    /// `--depth-scale`.
    pub scale: f64,
    /// `--allow-odd-depth`: warn instead of failing the frame.
    pub allow_odd: bool,
}

/// Where a frame's depth came from: what the flags can change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DepthSource {
    /// A file whose unit is fixed by its format (16-bit PNG: mm); only `--depth-scale` applies.
    FixedMm,
    /// A file whose unit `--depth-units` gives (TIFF, NPY).
    File,
    /// A bag topic whose encoding gives the unit (mm per raw value: 1 for 16UC1, 1000 for 32FC1)
    /// unless `--depth-units` overrides it.
    Bag(f64),
}

/// The flags that turn raw values into `mm_per_raw` mm each, for `source`.
fn advice(mm_per_raw: f64, source: DepthSource) -> String {
    let k = mm_per_raw;
    let scale = |k: f64| format!("--depth-scale {}", fmt_num(k));
    match source {
        DepthSource::FixedMm if (k - 1.0).abs() < 1e-9 => "leave out --depth-scale".into(),
        DepthSource::FixedMm => format!("pass {} (a 16-bit PNG holds mm x F)", scale(k)),
        _ if (k - 1000.0).abs() < 1e-6 => "depth looks like metres; pass `--depth-units m`".into(),
        _ if (k - 1.0).abs() < 1e-9 => "depth looks like millimetres; pass `--depth-units mm`".into(),
        _ => format!("pass `--depth-units mm {}`", scale(k)),
    }
}

fn fmt_num(v: f64) -> String {
    let s = format!("{v:.6}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

impl DepthFlags {
    /// Checks `--depth-scale` (a finite number > 0), before any work.
    pub fn check_scale(&self) -> Result<()> {
        if !(self.scale.is_finite() && self.scale > 0.0) {
            return Err(Error::invalid(format!(
                "--depth-scale {}: expected a number > 0 (mm = value x F)",
                self.scale
            )));
        }
        Ok(())
    }

    /// mm per raw value as applied to a frame from `source`.
    pub fn applied(&self, source: DepthSource) -> f64 {
        let unit = match (source, self.units) {
            (DepthSource::Bag(conv), None) => conv,
            (_, u) => u.unwrap_or_default().mm_per_unit(),
        };
        unit * self.scale
    }

    /// Checks frame `stem`'s depth (mm, `width` wide) with its boxes and `fx_px`: an error naming
    /// the likely cause and the flag to pass, or with `--allow-odd-depth` a warning on stderr.
    pub fn check(
        &self,
        stem: &str,
        depth_mm: &[f32],
        width: u32,
        dets: &[Detection],
        fx_px: f64,
        source: DepthSource,
    ) -> Result<()> {
        let boxes: Vec<_> = dets.iter().map(|d| d.bbox).collect();
        let c = check_depth_scale(depth_mm, width, &boxes, fx_px);
        let Some(f) = c.factor else { return Ok(()) };
        let fix = if f.is_nan() {
            "check the depth's units and --depth-scale".to_string()
        } else {
            advice(self.applied(source) * f, source)
        };
        let msg = format!("depth is implausible: {}; {fix} (or --allow-odd-depth to go on)", c.describe());
        if self.allow_odd {
            eprintln!("citrus-loc: warning: {stem}: {msg}");
            return Ok(());
        }
        Err(Error::invalid(msg))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn advice_names_the_flag() {
        assert_eq!(advice(1000.0, DepthSource::File), "depth looks like metres; pass `--depth-units m`");
        assert_eq!(advice(1.0, DepthSource::Bag(1000.0)), "depth looks like millimetres; pass `--depth-units mm`");
        assert!(advice(10.0, DepthSource::FixedMm).contains("--depth-scale 10 "));
        assert!(advice(0.1, DepthSource::File).contains("--depth-scale 0.1`"));
    }
}
