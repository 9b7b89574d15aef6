//! Segmentation chain: (a) 8 boxes of 160x160 on a 1920x1080 frame, (b) the whole frame as one box,
//! (c) 64 boxes; CPU and GPU paths. After criterion, the same cases run through OpenCV
//! (benches/peer_opencv_segment.py) and a table of medians and ratios is printed.

use citrus_loc::Backend;
use citrus_loc::segment::{BoxItem, PixelBox, SegmentParams, Segmenter};
use criterion::{Criterion, criterion_group};
use image::RgbImage;
use std::path::PathBuf;
use std::time::Instant;

fn frame() -> RgbImage {
    let mut s = 0x2545_F491_4F6C_DD1Du64;
    let mut rnd = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    let discs: Vec<(f32, f32, f32)> =
        (0..70).map(|_| ((rnd() % 1920) as f32, (rnd() % 1080) as f32, 40.0 + (rnd() % 50) as f32)).collect();
    RgbImage::from_fn(1920, 1080, |x, y| {
        let n = (rnd() % 25) as u8;
        for &(cx, cy, r) in &discs {
            if (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2) <= r * r {
                return image::Rgb([225 + n, 120 + n, 15 + n]);
            }
        }
        image::Rgb([40 + n, 110 + n, 35 + n])
    })
}

fn cases() -> Vec<(&'static str, Vec<PixelBox>)> {
    let grid = |n: usize, size: f32| -> Vec<PixelBox> {
        (0..n)
            .map(|i| {
                let (cols, _) = (((n as f32).sqrt().ceil()) as usize, 0);
                let (gx, gy) = ((i % cols) as f32, (i / cols) as f32);
                PixelBox {
                    x: 20.0 + gx * (1880.0 - size) / cols as f32,
                    y: 20.0 + gy * (1040.0 - size) / cols as f32,
                    w: size,
                    h: size,
                }
            })
            .collect()
    };
    vec![
        ("a_8x160", grid(8, 160.0)),
        ("b_full_frame", vec![PixelBox { x: 0.0, y: 0.0, w: 1920.0, h: 1080.0 }]),
        ("c_64x160", grid(64, 160.0)),
    ]
}

fn median_ms(mut f: impl FnMut(), reps: usize) -> f64 {
    f();
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(|a, b| a.total_cmp(b));
    t[t.len() / 2]
}

fn bench(c: &mut Criterion) {
    let frame = frame();
    let params = SegmentParams::default();
    let mut backends = vec![("cpu", Segmenter::new(Backend::Cpu).expect("cpu"))];
    match Segmenter::new(Backend::Gpu) {
        Ok(g) => {
            println!("GPU adapter: {}", g.backend().adapter);
            backends.push(("gpu", g));
        }
        Err(e) => println!("no GPU adapter ({e}): CPU only"),
    }
    let mut g = c.benchmark_group("segment");
    g.sample_size(10);
    for (name, boxes) in cases() {
        let items: Vec<BoxItem> = boxes.iter().map(|&bbox| BoxItem { frame: 0, bbox }).collect();
        for (bname, seg) in &backends {
            g.bench_function(format!("{name}/{bname}"), |b| {
                b.iter(|| seg.run(&[&frame], &items, &params).expect("run"))
            });
        }
    }
    g.finish();

    // One run, three implementations, same inputs: the table of medians and ratios.
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target").join("bench_inputs");
    std::fs::create_dir_all(&dir).expect("bench dir");
    let png = dir.join("segment_frame.png");
    frame.save(&png).expect("save frame");
    println!("\n| case | CPU median ms | GPU median ms | OpenCV median ms | OpenCV / CPU |");
    println!("|---|---|---|---|---|");
    for (name, boxes) in cases() {
        let items: Vec<BoxItem> = boxes.iter().map(|&bbox| BoxItem { frame: 0, bbox }).collect();
        let json = dir.join(format!("segment_{name}.json"));
        std::fs::write(&json, serde_json::to_string(&boxes).expect("json")).expect("write boxes");
        let ours: Vec<f64> = backends
            .iter()
            .map(|(_, s)| median_ms(|| drop(s.run(&[&frame], &items, &params).expect("run")), 15))
            .collect();
        let peer = std::process::Command::new("python3")
            .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/benches/peer_opencv_segment.py"))
            .arg(&png)
            .arg(&json)
            .arg("15")
            .output();
        let (peer_ms, peer_t) = match peer {
            Ok(o) if o.status.success() => {
                let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_default();
                (v["median_ms"].as_f64(), v["t"].clone())
            }
            _ => (None, serde_json::Value::Null),
        };
        let ts: Vec<u8> =
            backends[0].1.run(&[&frame], &items, &params).expect("run").boxes.iter().map(|b| b.t).collect();
        if peer_t != serde_json::Value::Null {
            assert_eq!(serde_json::json!(ts), peer_t, "{name}: OpenCV's t differ: not the same work");
        }
        let gpu = ours.get(1).map(|v| format!("{v:.2}")).unwrap_or("-".into());
        match peer_ms {
            Some(p) => println!("| {name} | {:.2} | {gpu} | {p:.2} | {:.2}x |", ours[0], p / ours[0]),
            None => println!("| {name} | {:.2} | {gpu} | (python3 + cv2 absent) | - |", ours[0]),
        }
    }
}

criterion_group!(benches, bench);

fn main() {
    benches();
    criterion::Criterion::default().configure_from_args().final_summary();
}
