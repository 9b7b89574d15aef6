//! Random corruptions of PNG, JPEG, NPY, TIFF and camera JSON/YAML files: every reader returns an
//! error or a valid result, never a panic, and never hangs (a watchdog fails the test). Boxes JSON
//! goes through the whole `citrus-loc segment --boxes` command (random byte corruptions and crafted
//! hostile values: huge and tiny numbers, wrong types, deep nesting, many boxes): each case exits with
//! a result or an error message, never a panic, a crash or a hang (a time limit per case).

mod common;

use citrus_loc::restore::depth_io::{DepthReadOptions, read_depth, write_npy_f32, write_png_u16, write_tiff_f32};
use rand::{Rng, SeedableRng};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const ROUNDS: usize = 60;

fn mutate(rng: &mut rand_chacha::ChaCha8Rng, src: &[u8]) -> Vec<u8> {
    let mut b = src.to_vec();
    match rng.gen_range(0..4) {
        0 => b.truncate(rng.gen_range(0..b.len())),
        1 => {
            for _ in 0..rng.gen_range(1..8) {
                let i = rng.gen_range(0..b.len());
                b[i] = rng.r#gen();
            }
        }
        2 => {
            let i = rng.gen_range(0..b.len());
            let n = rng.gen_range(1..16);
            b.splice(i..i, (0..n).map(|_| rng.r#gen::<u8>()));
        }
        _ => {
            // Large values in the header, where sizes live.
            let i = rng.gen_range(0..b.len().min(64));
            b[i] = 0xFF;
        }
    }
    b
}

fn sources(dir: &Path) -> Vec<(PathBuf, &'static str)> {
    let jpeg = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/jpeg/progressive_420.jpg");
    let img = image::RgbImage::from_fn(24, 16, |x, y| image::Rgb([(x * 9) as u8, (y * 13) as u8, 90]));
    let png = dir.join("rgb.png");
    img.save(&png).unwrap();
    let depth: Vec<f32> = (0..24 * 16).map(|i| 500.0 + i as f32).collect();
    let (tif, npy, dpng) = (dir.join("d.tif"), dir.join("d.npy"), dir.join("d.png"));
    write_tiff_f32(&tif, 24, 16, &depth).unwrap();
    write_npy_f32(&npy, 24, 16, &depth).unwrap();
    write_png_u16(&dpng, 24, 16, depth.iter().map(|&d| d as u16).collect()).unwrap();
    let cam_json = dir.join("c.json");
    std::fs::write(&cam_json, r#"{"fx":500,"fy":500,"cx":12,"cy":8,"width":24,"height":16}"#).unwrap();
    let cam_yaml = dir.join("c.yaml");
    std::fs::write(
        &cam_yaml,
        "image_width: 24\nimage_height: 16\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [500.0, 0.0, 12.0, 0.0, 500.0, 8.0, 0.0, 0.0, 1.0]\n",
    )
    .unwrap();
    vec![
        (jpeg, "image"),
        (png, "image"),
        (tif, "depth"),
        (npy, "depth"),
        (dpng, "depth"),
        (cam_json, "camera"),
        (cam_yaml, "camera"),
    ]
}

fn read(kind: &str, p: &Path) -> bool {
    match kind {
        "image" => citrus_loc::image_io::load_rgb(p).is_ok(),
        "depth" => read_depth(p, &DepthReadOptions::default()).map_err(|e| eprintln!("{e}")).is_ok(),
        _ => citrus_loc::camera::CameraIntrinsics::load(p, None).is_ok(),
    }
}

#[test]
fn random_corruptions_give_an_error_or_a_valid_result() {
    let seed = common::seed("random_corruptions_give_an_error_or_a_valid_result", 10);
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let dir = tempfile::tempdir().unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut counts = Vec::new();
        for (src, kind) in sources(dir.path()) {
            assert!(read(kind, &src), "the clean {} must read", src.display());
            let bytes = std::fs::read(&src).unwrap();
            let ext = src.extension().unwrap().to_str().unwrap().to_string();
            let mut ok = 0;
            for r in 0..ROUNDS {
                let p = dir.path().join(format!("m{r}.{ext}"));
                std::fs::write(&p, mutate(&mut rng, &bytes)).unwrap();
                let res = std::panic::catch_unwind(|| read(kind, &p));
                assert!(res.is_ok(), "seed {seed}: reading a corrupted {} panicked", src.display());
                ok += res.unwrap() as usize;
            }
            counts.push((ext, ok));
        }
        tx.send(counts).unwrap();
    });
    let counts = rx.recv_timeout(Duration::from_secs(120)).expect("a reader hung or panicked");
    println!("valid results out of {ROUNDS} corruptions: {counts:?}");
}

/// Most time one `segment` case may take before it counts as a hang.
const CASE_LIMIT: Duration = Duration::from_secs(30);

/// Runs `citrus-loc segment` (CPU) on `rgb` with the boxes file `boxes`: `Ok(true)` for a result (exit
/// 0, `segment.json` written), `Ok(false)` for an error message (exit 1), `Err` for a panic, a crash
/// or a run past [`CASE_LIMIT`] (then killed).
fn segment_boxes(rgb: &Path, boxes: &Path, out: &Path) -> Result<bool, String> {
    let _ = std::fs::remove_dir_all(out);
    let log = out.with_extension("log");
    let mut child = Command::new(env!("CARGO_BIN_EXE_citrus-loc"))
        .args(["segment", "--backend", "cpu", "--rgb"])
        .arg(rgb)
        .arg("--boxes")
        .arg(boxes)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).expect("log"))
        .spawn()
        .expect("citrus-loc");
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if t0.elapsed() > CASE_LIMIT {
            let _ = child.kill();
            let _ = child.wait();
            return Err(format!("still running after {CASE_LIMIT:?}"));
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let err = std::fs::read_to_string(&log).unwrap_or_default();
    match status.code() {
        Some(0) if out.join("segment.json").exists() => Ok(true),
        Some(1) if err.starts_with("citrus-loc: ") && !err.contains("panicked") => Ok(false),
        _ => Err(format!("{status}: {err}")),
    }
}

/// Boxes files a careless or hostile user could give, each as its text.
fn hostile_boxes() -> Vec<(&'static str, String)> {
    let b = |x: &str, y: &str, w: &str, h: &str| format!(r#"[{{"x":{x},"y":{y},"w":{w},"h":{h}}}]"#);
    let many: Vec<String> =
        (0..200).map(|i| format!(r#"{{"x":{},"y":{},"w":9,"h":7}}"#, i % 50, (i / 50) % 40)).collect();
    vec![
        ("huge position", b("1e308", "8", "30", "24")),
        ("huge size", b("10", "8", "1e308", "1e308")),
        ("past f32", b("10", "8", "1e39", "24")),
        ("past f64", b("10", "8", "1e400", "24")),
        ("negative huge", b("-1e308", "-1e308", "1e308", "1e308")),
        ("negative size", b("10", "8", "-30", "24")),
        ("zero size", b("10", "8", "0", "0")),
        ("subnormal size", b("10", "8", "1e-45", "1e-45")),
        ("large but finite", b("0", "0", "1e7", "1e7")),
        ("long number", b(&format!("1{}", "0".repeat(5000)), "8", "30", "24")),
        ("string number", b("\"10\"", "8", "30", "24")),
        ("null", b("null", "8", "30", "24")),
        ("bool", b("true", "8", "30", "24")),
        ("nested", b("[10]", "8", "30", "24")),
        ("NaN literal", b("NaN", "8", "30", "24")),
        ("missing field", r#"[{"x":10,"y":8,"w":30}]"#.into()),
        ("unknown field", r#"[{"x":10,"y":8,"w":30,"h":24,"z":1e308}]"#.into()),
        ("an object", r#"{"x":10,"y":8,"w":30,"h":24}"#.into()),
        ("empty list", "[]".into()),
        ("a string", "\"boxes\"".into()),
        ("JSON null", "null".into()),
        ("empty file", String::new()),
        ("deep nesting", "[".repeat(100_000)),
        ("deep closed nesting", format!("{}{}", "[".repeat(5000), "]".repeat(5000))),
        ("byte order mark", format!("\u{feff}{}", b("10", "8", "30", "24"))),
        ("many boxes", format!("[{}]", many.join(","))),
    ]
}

#[test]
fn corrupted_and_hostile_boxes_json_give_an_error_or_a_valid_result() {
    let seed = common::seed("corrupted_and_hostile_boxes_json_give_an_error_or_a_valid_result", 11);
    let dir = tempfile::tempdir().unwrap();
    let rgb = dir.path().join("rgb.png");
    image::RgbImage::from_fn(64, 48, |x, y| {
        let fruit = (x as i32 - 24).pow(2) + (y as i32 - 20).pow(2) < 120;
        image::Rgb(if fruit { [230, 140, 20] } else { [40, 110 + (x % 7) as u8, 35] })
    })
    .save(&rgb)
    .unwrap();
    let clean = r#"[{"x":12,"y":8,"w":26,"h":24},{"x":40.5,"y":20,"w":18,"h":20.25},{"x":-5,"y":30,"w":20,"h":30}]"#;
    let mut cases: Vec<(String, Vec<u8>)> =
        hostile_boxes().into_iter().map(|(n, t)| (n.to_string(), t.into_bytes())).collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    for r in 0..ROUNDS {
        cases.push((format!("corruption {r}"), mutate(&mut rng, clean.as_bytes())));
    }
    let p = dir.path().join("boxes.json");
    std::fs::write(&p, clean).unwrap();
    assert_eq!(segment_boxes(&rgb, &p, &dir.path().join("clean")), Ok(true), "the clean boxes must segment");
    let mut valid = Vec::new();
    for (i, (name, bytes)) in cases.iter().enumerate() {
        let p = dir.path().join(format!("b{i}.json"));
        std::fs::write(&p, bytes).unwrap();
        match segment_boxes(&rgb, &p, &dir.path().join(format!("out{i}"))) {
            Ok(true) => valid.push(name.as_str()),
            Ok(false) => {}
            Err(e) => panic!(
                "seed {seed}: boxes case '{name}' ({}): {e}",
                String::from_utf8_lossy(bytes).chars().take(200).collect::<String>()
            ),
        }
    }
    println!("{} of {} boxes cases gave a result: {valid:?}", valid.len(), cases.len());
    // A value past f32 names the file, the box and the field (it would else become an infinite box).
    for (text, field) in [
        (r#"[{"x":1,"y":1,"w":9,"h":9},{"x":1e308,"y":8,"w":30,"h":24}]"#, "box 1: x = 1e308"),
        (r#"[{"x":10,"y":8,"w":1e39,"h":24}]"#, "box 0: w = 1e39"),
    ] {
        let p = dir.path().join("wide.json");
        std::fs::write(&p, text).unwrap();
        let out = dir.path().join("wide");
        assert_eq!(segment_boxes(&rgb, &p, &out), Ok(false));
        let err = std::fs::read_to_string(out.with_extension("log")).unwrap();
        assert!(err.contains("wide.json") && err.contains(field), "{err}");
    }
}
