//! Random corruptions of PNG, JPEG, NPY, TIFF and camera JSON/YAML files: every reader returns an
//! error or a valid result, never a panic, and never hangs (a watchdog fails the test).

mod common;

use citrus_loc::restore::depth_io::{DepthReadOptions, read_depth, write_npy_f32, write_png_u16, write_tiff_f32};
use rand::{Rng, SeedableRng};
use std::path::{Path, PathBuf};
use std::time::Duration;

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
