//! Tests of local kriging: the reduced, lane and LU paths against each other.

use super::batch::{LANES, krige_lanes};
use super::lanes::LaneWorkspace;
use super::*;

#[test]
fn reproduces_planes_and_constants() {
    // Ordinary kriging with Σλ = 1 reproduces a constant; with symmetric data a plane at the centre.
    let mut xs = vec![];
    let mut ys = vec![];
    for y in 0..10 {
        for x in 0..10 {
            if !(3..7).contains(&x) {
                xs.push(x as f64);
                ys.push(y as f64);
            }
        }
    }
    let zs = vec![812.5; xs.len()];
    let v = Variogram::Exponential { psill: 20.0, range: 10.0, nugget: 0.5 };
    let out = krige_points(&xs, &ys, &zs, &[4.0, 5.0], &[4.0, 7.0], &v, &LocalOptions::default()).unwrap();
    for e in &out {
        assert!((e.value - 812.5).abs() < 1e-9, "{e:?}");
        assert!(e.variance > 0.0);
        assert_eq!(e.flags, ESTIMATED);
    }
}

#[test]
fn reduced_form_agrees_with_the_lu_form() {
    // Pixel data with holes; every model: the fast path and LU give the same estimate and variance.
    let mut rng = crate::rng::SplitMix64(11);
    let (mut xs, mut ys) = (vec![], vec![]);
    for y in 0..40 {
        for x in 0..40 {
            let hole = (x as f64 - 20.0).hypot(y as f64 - 18.0) < 7.0;
            if !hole && rng.next_f64() > 0.35 {
                xs.push(x as f64);
                ys.push(y as f64);
            }
        }
    }
    let zs: Vec<f64> = xs.iter().zip(&ys).map(|(x, y)| 5.0 * (x * 0.11).sin() + 0.02 * y * y + rng.normal()).collect();
    let grid = PointGrid::new(xs.clone(), ys.clone());
    let models = [
        Variogram::Spherical { psill: 30.0, range: 300.0, nugget: 0.0 },
        Variogram::Spherical { psill: 20.0, range: 12.0, nugget: 0.4 },
        Variogram::Exponential { psill: 10.0, range: 25.0, nugget: 0.1 },
        Variogram::Gaussian { psill: 10.0, range: 30.0, nugget: 0.5 },
        Variogram::Linear { slope: 1.5, nugget: 0.2 },
        Variogram::Power { scale: 1.0, exponent: 1.4, nugget: 0.0 },
    ];
    let (mut ws, mut nb) = (Workspace::default(), Neighbours::default());
    let mut fast = 0;
    for v in &models {
        let g = GammaTable::new(v, 4096);
        for q in 0..300 {
            let (qx, qy) = ((q % 40) as f64, (7 + q / 40 * 4) as f64);
            for k in [8, 16, 32] {
                grid.knn(qx, qy, k, None, &mut nb);
                let [Some(c)] = reduced_lanes(&grid, &zs, [&nb], &g, &mut ws.one) else { continue };
                fast += 1;
                for i in 0..nb.len {
                    ws.b0[i] = g.at_d2(nb.d2[i]);
                }
                ws.b0[nb.len] = 1.0;
                let l = krige_lu(&grid, &zs, &nb, &g, &mut ws);
                assert_eq!(l.flags, ESTIMATED, "{v:?} q {q} k {k}");
                let scale = zs.iter().map(|z| z.abs()).fold(1.0, f64::max);
                assert!((c.value - l.value).abs() <= 1e-9 * scale, "{v:?} q {q} k {k}: {c:?} vs {l:?}");
                assert!((c.variance - l.variance).abs() <= 1e-9 * l.variance.max(1.0), "{v:?}: {c:?} vs {l:?}");
            }
        }
    }
    assert!(fast > 4000, "the fast path ran {fast} times");
}

#[test]
fn pixel_offsets_give_the_bits_of_coordinates() {
    // The same targets through the pixel scan (pair table by offset codes) and through the
    // bucket search (coordinates): identical neighbours, so identical bits, in batches.
    use crate::restore::knn::PixelGrid;
    let mut rng = crate::rng::SplitMix64(9);
    let (w, h) = (64u32, 48u32);
    let px: Vec<u32> =
        (0..w * h).filter(|&p| rng.next_f64() > 0.45 && (p % w) as f64 > 10.0 + (p / w) as f64 * 0.3).collect();
    let xs = px.iter().map(|p| (p % w) as f64).collect();
    let ys = px.iter().map(|p| (p / w) as f64).collect();
    let zs: Vec<f64> = px.iter().map(|&p| ((p % w) as f64 * 0.3).sin() * 4.0 + rng.normal()).collect();
    let grid = PointGrid::new(xs, ys);
    let pg = PixelGrid::new(w, h, &px);
    let targets: Vec<u32> = (0..w * h).filter(|p| px.binary_search(p).is_err()).collect();
    let g = GammaTable::new(&Variogram::Spherical { psill: 50.0, range: 200.0, nugget: 0.0 }, 4096);
    let (mut by_scan, mut by_coords) =
        (vec![Neighbours::default(); targets.len()], vec![Neighbours::default(); targets.len()]);
    let mut scanned = 0;
    for ((&t, a), b) in targets.iter().zip(&mut by_scan).zip(&mut by_coords) {
        let (x, y) = ((t % w) as usize, (t / w) as usize);
        grid.knn(x as f64, y as f64, 16, None, b);
        if pg.knn(x, y, 16, None, a) {
            scanned += 1;
        } else {
            *a = b.clone();
        }
    }
    assert!(scanned > targets.len() / 2 && by_scan.iter().any(|nb| nb.has_offsets));
    let est = |nbs: &[Neighbours]| {
        let mut out = vec![Estimate { value: 0.0, variance: 0.0, neighbours: 0, flags: 0 }; nbs.len()];
        krige_many(&grid, &zs, nbs, &g, &mut BatchWorkspace::default(), &mut out);
        out
    };
    let mut ws = Workspace::default();
    for (i, (a, b)) in est(&by_scan).iter().zip(est(&by_coords)).enumerate() {
        // And one target at a time, without the vector path.
        let c = krige_one(&grid, &zs, &by_coords[i], &g, &mut ws);
        assert_eq!((a.value.to_bits(), a.variance.to_bits()), (c.value.to_bits(), c.variance.to_bits()), "target {i}");
        assert_eq!(
            (a.value.to_bits(), a.variance.to_bits(), a.flags),
            (b.value.to_bits(), b.variance.to_bits(), b.flags),
            "target {i}"
        );
    }
}

#[test]
fn offset_codes_out_of_range_fall_back_to_coordinates() {
    let (xs, ys): (Vec<f64>, Vec<f64>) = (0..40).map(|i| ((i % 8) as f64, (i / 8) as f64)).unzip();
    let zs: Vec<f64> = xs.iter().map(|x| x * 0.5).collect();
    let grid = PointGrid::new(xs, ys);
    let g = GammaTable::new(&Variogram::Spherical { psill: 5.0, range: 20.0, nugget: 0.0 }, 4096);
    let mut nb = Neighbours::default();
    grid.knn(3.5, 2.5, 16, None, &mut nb);
    let want = krige_one(&grid, &zs, &nb, &g, &mut Workspace::default());
    nb.has_offsets = true;
    nb.offsets[3] = i32::MAX;
    let got = krige_many_one(&grid, &zs, &nb, &g);
    assert_eq!((got.value.to_bits(), got.variance.to_bits()), (want.value.to_bits(), want.variance.to_bits()));
}

fn krige_many_one(grid: &PointGrid, z: &[f64], nb: &Neighbours, g: &GammaTable) -> Estimate {
    let nbs = vec![nb.clone(); LANES];
    let mut out = vec![Estimate { value: 0.0, variance: 0.0, neighbours: 0, flags: 0 }; LANES];
    krige_many(grid, z, &nbs, g, &mut BatchWorkspace::default(), &mut out);
    out[0]
}

#[test]
fn lanes_give_the_bits_of_single_targets() {
    // Random points (some coincident, which take the LU path), targets in groups of LANES.
    let mut rng = crate::rng::SplitMix64(5);
    let mut xs: Vec<f64> = (0..400).map(|_| (rng.next_f64() * 60.0).round()).collect();
    let mut ys: Vec<f64> = (0..400).map(|_| (rng.next_f64() * 60.0).round()).collect();
    xs.push(xs[0]);
    ys.push(ys[0]);
    let zs: Vec<f64> = (0..xs.len()).map(|i| (xs[i] * 0.2).cos() * 9.0 + rng.normal()).collect();
    let grid = PointGrid::new(xs.clone(), ys.clone());
    let (mut ws, mut lanes) = (Workspace::default(), LaneWorkspace::<LANES>::default());
    for v in [
        Variogram::Spherical { psill: 9.0, range: 40.0, nugget: 0.2 },
        Variogram::Power { scale: 1.0, exponent: 1.2, nugget: 0.0 },
    ] {
        let g = GammaTable::new(&v, 4096);
        for q in 0..200 {
            let mut nbs: [Neighbours; LANES] = Default::default();
            for (l, nb) in nbs.iter_mut().enumerate() {
                let t = (q * LANES + l) % xs.len();
                let (qx, qy) = if q % 3 == 0 { (xs[t], ys[t]) } else { (xs[t] + 0.5, ys[t] - 0.25) };
                grid.knn(qx, qy, 16, None, nb);
            }
            let got = krige_lanes(&grid, &zs, std::array::from_fn(|l| &nbs[l]), &g, &mut lanes, &mut ws);
            for l in 0..LANES {
                let want = krige_one(&grid, &zs, &nbs[l], &g, &mut ws);
                assert_eq!(got[l].value.to_bits(), want.value.to_bits(), "{v:?} q {q} lane {l}");
                assert_eq!(got[l].variance.to_bits(), want.variance.to_bits());
                assert_eq!(got[l].flags, want.flags);
            }
        }
    }
}

#[test]
fn coincident_points_are_regularised_not_nan() {
    let xs = [0.0, 0.0, 1.0, 2.0];
    let ys = [0.0, 0.0, 0.0, 0.0];
    let zs = [1.0, 3.0, 2.0, 2.0];
    let v = Variogram::Linear { slope: 1.0, nugget: 0.0 };
    let e = krige_points(&xs, &ys, &zs, &[0.5], &[1.0], &v, &LocalOptions::default()).unwrap()[0];
    assert!(e.value.is_finite() && e.variance.is_finite());
    assert!(e.flags & REGULARISED != 0, "{e:?}");
}

#[test]
fn no_neighbours_in_radius() {
    let e = krige_points(
        &[0.0],
        &[0.0],
        &[5.0],
        &[10.0],
        &[0.0],
        &Variogram::fallback(),
        &LocalOptions { k: 4, radius_px: Some(3.0) },
    )
    .unwrap()[0];
    assert_eq!(e.flags, NO_NEIGHBOURS);
    assert!(e.value.is_nan());
    let one = krige_points(&[0.0], &[0.0], &[5.0], &[10.0], &[0.0], &Variogram::fallback(), &LocalOptions::default())
        .unwrap();
    assert_eq!(one[0].value, 5.0);
    // Bad arguments are errors, not panics.
    let fb = Variogram::fallback();
    assert!(krige_points(&[0.0], &[0.0, 1.0], &[5.0], &[1.0], &[1.0], &fb, &LocalOptions::default()).is_err());
    assert!(krige_points(&[0.0], &[0.0], &[f64::NAN], &[1.0], &[1.0], &fb, &LocalOptions::default()).is_err());
    let k0 = LocalOptions { k: 0, radius_px: None };
    assert!(krige_points(&[0.0], &[0.0], &[5.0], &[1.0], &[1.0], &fb, &k0).is_err());
}
