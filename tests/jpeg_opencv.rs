//! JPEG decoding equals OpenCV's `cv2.imread` and Pillow (libjpeg-turbo) bit for bit: the hashes in
//! tests/data/jpeg/goldens.json come from scripts/jpeg_goldens.py.

mod common;

use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

fn data_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/jpeg")
}

fn goldens() -> serde_json::Value {
    let text = std::fs::read_to_string(data_dir().join("goldens.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn decoded_hash(path: &Path) -> (u32, u32, String) {
    let img = citrus_loc::image_io::load_rgb(path).unwrap_or_else(|e| panic!("{e}"));
    let hash = Sha256::digest(img.as_raw());
    let hex: String = hash.iter().map(|b| format!("{b:02x}")).collect();
    (img.width(), img.height(), hex)
}

fn check(entry: &serde_json::Value, path: &Path) {
    let (w, h, hash) = decoded_hash(path);
    let name = entry["file"].as_str().unwrap();
    assert_eq!((w as u64, h as u64), (entry["width"].as_u64().unwrap(), entry["height"].as_u64().unwrap()), "{name}");
    assert_eq!(hash, entry["cv2_sha256"].as_str().unwrap(), "{name}: pixels differ from cv2.imread");
    assert_eq!(hash, entry["pillow_sha256"].as_str().unwrap(), "{name}: pixels differ from Pillow");
}

#[test]
fn small_jpegs_decode_to_the_pixels_of_opencv_and_pillow() {
    let g = goldens();
    let files = g["files"].as_array().unwrap();
    // Baseline and progressive, three subsamplings, eight orientations, grey.
    assert_eq!(files.len(), 15);
    for e in files {
        check(e, &data_dir().join(e["file"].as_str().unwrap()));
    }
}

#[test]
fn exif_orientation_is_applied_as_opencv_does() {
    let (w1, h1, _) = decoded_hash(&data_dir().join("orientation_1.jpg"));
    let (w6, h6, _) = decoded_hash(&data_dir().join("orientation_6.jpg"));
    assert_eq!((w1, h1), (40, 24));
    assert_eq!((w6, h6), (24, 40), "orientation 6 turns the image a quarter");
}

#[test]
fn the_orchard_jpeg_decodes_to_the_pixels_of_opencv() {
    let g = goldens();
    let Some(path) =
        common::shared_data("the_orchard_jpeg_decodes_to_the_pixels_of_opencv", "orange/orchard_113749.jpg")
    else {
        return;
    };
    check(&g["shared"], &path);
}

#[test]
fn content_sniffing_decodes_a_jpeg_named_png_with_libjpeg() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("really_a_jpeg.png");
    std::fs::copy(data_dir().join("baseline_420.jpg"), &p).unwrap();
    let g = goldens();
    check(&g["files"][0], &p);
}

#[test]
fn truncated_jpegs_are_errors_naming_the_file() {
    let bytes = std::fs::read(data_dir().join("progressive_420.jpg")).unwrap();
    let bytes2 = std::fs::read(data_dir().join("baseline_444.jpg")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    for (i, src) in [&bytes, &bytes2].into_iter().enumerate() {
        for frac in [0.3, 0.6, 0.9] {
            let p = dir.path().join(format!("cut_{i}_{frac}.jpg"));
            std::fs::write(&p, &src[..(src.len() as f64 * frac) as usize]).unwrap();
            let e = citrus_loc::image_io::load_rgb(&p).expect_err("a truncated JPEG must not decode").to_string();
            assert!(e.contains(&p.display().to_string()), "{e}");
        }
        // Only the end-of-image marker missing is a truncation too.
        let p = dir.path().join(format!("no_eoi_{i}.jpg"));
        std::fs::write(&p, &src[..src.len() - 2]).unwrap();
        assert!(citrus_loc::image_io::load_rgb(&p).is_err());
    }
}

#[test]
fn truncated_pngs_are_errors_naming_the_file() {
    let img = image::RgbImage::from_fn(64, 48, |x, y| image::Rgb([(x * 4) as u8, (y * 5) as u8, ((x ^ y) * 3) as u8]));
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("full.png");
    citrus_loc::image_io::save_rgb_png(&full, &img).unwrap();
    let bytes = std::fs::read(&full).unwrap();
    for frac in [0.3, 0.6, 0.95] {
        let p = dir.path().join(format!("cut_{frac}.png"));
        std::fs::write(&p, &bytes[..(bytes.len() as f64 * frac) as usize]).unwrap();
        let e = citrus_loc::image_io::load_rgb(&p).expect_err("a truncated PNG must not decode").to_string();
        assert!(e.contains(&p.display().to_string()), "{e}");
    }
    assert_eq!(citrus_loc::image_io::load_rgb(&full).unwrap(), img);
}

#[test]
fn special_files_are_refused_as_images() {
    let dir = tempfile::tempdir().unwrap();
    let zero = dir.path().join("zero.jpg");
    std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
    let e = citrus_loc::image_io::load_rgb(&zero).unwrap_err().to_string();
    assert!(e.contains("zero.jpg") && e.contains("not a regular file"), "{e}");
    let e = citrus_loc::image_io::load_rgb(dir.path()).unwrap_err().to_string();
    assert!(e.contains("folder"), "{e}");
}
