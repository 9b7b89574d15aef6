//! The tracker on hand-made drive-bys: a fruit that a leaf cuts in two, and one that a leaf hides
//! for a few frames.

use super::*;

const CAM: CameraIntrinsics =
    CameraIntrinsics { fx_px: 700.0, fy_px: 700.0, cx_px: 640.0, cy_px: 360.0, width: 1280, height: 720 };

/// A fruit 60 px across at 600 mm; its visible part is `x0..x1, y0..y1` px.
fn piece(x0: f32, x1: f32, y0: f32, y1: f32) -> Observation {
    Observation {
        bbox: PixelBox { x: x0, y: y0, w: x1 - x0, h: y1 - y0 },
        score: 0.9,
        centre_mm: None,
        depth_mm: Some(600.0),
        size_mm: [Some(60.0); 3],
    }
}

/// Tracks `frames` and returns the tracker and every frame's track serials.
fn run(options: TrackOptions, frames: &[Vec<Observation>]) -> (Tracker, Vec<Vec<Option<u64>>>) {
    let mut t = Tracker::new(options).unwrap();
    let serials = frames.iter().map(|f| t.update_observations(&CAM, f).iter().map(|x| x.track).collect()).collect();
    (t, serials)
}

/// The fruit's left edge in frame `k`: it slides 20 px a frame to the left.
fn left(k: usize) -> f32 {
    900.0 - 20.0 * k as f32
}

#[test]
fn a_fruit_cut_in_two_by_a_leaf_keeps_one_track() {
    // Whole for 5 frames, then a leaf across its middle leaves a top and a bottom piece for 4,
    // then whole again.
    let frames: Vec<Vec<Observation>> = (0..14)
        .map(|k| {
            let x = left(k);
            if (5..9).contains(&k) {
                vec![piece(x, x + 60.0, 300.0, 322.0), piece(x + 4.0, x + 56.0, 334.0, 360.0)]
            } else {
                vec![piece(x, x + 60.0, 300.0, 360.0)]
            }
        })
        .collect();
    let (t, serials) = run(TrackOptions::default(), &frames);
    assert_eq!(t.counted().len(), 1, "{serials:?}");
    // The track takes the larger piece (the bottom one, 52 x 26 px against 60 x 22).
    for s in &serials[5..9] {
        assert_eq!(s, &vec![None, Some(0)], "{serials:?}");
    }
    // Without the rule the second piece starts a track of its own, counted after 3 views.
    let (t, _) = run(TrackOptions { piece_extent: 0.0, ..Default::default() }, &frames);
    assert_eq!(t.counted().len(), 2);
}

#[test]
fn a_fruit_back_from_behind_a_leaf_keeps_its_identity() {
    // A leaf nearer the camera slides across the fruit faster than it does: it covers the fruit
    // from the right for 3 frames (the box narrows and its centre runs ahead of the fruit's),
    // hides it for 5, then uncovers it from the right for 3 frames.
    let frames: Vec<Vec<Observation>> = (0..20)
        .map(|k| {
            let x = left(k);
            // Three other fruit in plain view, from which the scene's motion is seen.
            let mut f: Vec<Observation> =
                [100.0, 450.0, 600.0].iter().map(|&y| piece(x - 300.0, x - 240.0, y, y + 60.0)).collect();
            f.extend(match k {
                0..6 => vec![piece(x, x + 60.0, 300.0, 360.0)],
                6..9 => vec![piece(x, x + 60.0 - 15.0 * (k - 5) as f32, 300.0, 360.0)],
                9..14 => vec![],
                14..17 => vec![piece(x + 60.0 - 15.0 * (k - 13) as f32, x + 60.0, 300.0, 360.0)],
                _ => vec![piece(x, x + 60.0, 300.0, 360.0)],
            });
            f
        })
        .collect();
    let (t, serials) = run(TrackOptions::default(), &frames);
    let counted = t.counted();
    assert_eq!(counted.len(), 4, "{serials:?}");
    let hidden = counted.iter().find(|c| c.frames < 20).expect("the hidden fruit's track");
    assert_eq!(hidden.frames, 15, "{serials:?}");
    assert_eq!(hidden.views.last().map(|v| v.frame), Some(19));
}
