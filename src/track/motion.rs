//! The frame-to-frame image motion of the whole scene, from the tracks' predicted boxes and the new
//! detections alone (no odometry): a camera that slides by T mm moves a fruit at depth Z by
//! `f T / Z` px, so every track's offsets to the detections near it are turned into mm at its own
//! depth, and the offset most tracks agree on (within a tolerance) wins a vote. Wrong pairings
//! scatter; the true motion is shared.

/// One track's view of the motion: its predicted centre (px) and its px per mm (f / Z; 1 when
/// the depth is unknown, the offsets then count in px).
#[derive(Debug, Clone, Copy)]
pub(crate) struct MotionProbe {
    pub centre: [f64; 2],
    pub px_per_mm: f64,
}

/// Most candidate detections per track in the vote (the nearest ones).
const PER_TRACK: usize = 3;

/// The shift (in mm at each track's depth, i.e. px / px_per_mm) most tracks agree on, or `None`
/// where no two tracks agree (a single track's nearest detection is taken when it is alone).
/// `search_px`: largest offset considered, px; `tol_mm`: how close two offsets must be to agree.
pub(crate) fn estimate_shift(
    probes: &[MotionProbe],
    dets: &[[f64; 2]],
    search_px: f64,
    tol_mm: f64,
) -> Option<[f64; 2]> {
    // (track, offset mm) candidates: each track's nearest detections within the search radius.
    let mut cands: Vec<(usize, [f64; 2])> = Vec::with_capacity(probes.len() * PER_TRACK);
    let mut near: Vec<(f64, usize)> = Vec::with_capacity(dets.len());
    for (ti, p) in probes.iter().enumerate() {
        near.clear();
        for (di, d) in dets.iter().enumerate() {
            let (ox, oy) = (d[0] - p.centre[0], d[1] - p.centre[1]);
            let r2 = ox * ox + oy * oy;
            if r2 <= search_px * search_px {
                near.push((r2, di));
            }
        }
        near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        for &(_, di) in near.iter().take(PER_TRACK) {
            let d = dets[di];
            cands.push((ti, [(d[0] - p.centre[0]) / p.px_per_mm, (d[1] - p.centre[1]) / p.px_per_mm]));
        }
    }
    if cands.is_empty() {
        return None;
    }
    let n_tracks = probes.len();
    let tol2 = tol_mm * tol_mm;
    // Support of a candidate: the number of tracks with a candidate within tol of it.
    let mut seen = vec![usize::MAX; n_tracks];
    let mut best: Option<(usize, f64, usize)> = None; // (support, |offset|², candidate)
    for (ci, &(_, c)) in cands.iter().enumerate() {
        let mut support = 0;
        for &(tj, o) in &cands {
            if seen[tj] != ci && (o[0] - c[0]).powi(2) + (o[1] - c[1]).powi(2) <= tol2 {
                seen[tj] = ci;
                support += 1;
            }
        }
        let mag = c[0] * c[0] + c[1] * c[1];
        let better = match best {
            None => true,
            Some((s, m, _)) => support > s || (support == s && mag < m),
        };
        if better {
            best = Some((support, mag, ci));
        }
    }
    let (support, _, ci) = best?;
    let distinct = {
        let mut t: Vec<usize> = cands.iter().map(|c| c.0).collect();
        t.dedup();
        t.len()
    };
    if support < 2 && distinct > 1 {
        return None;
    }
    // Refine: the mean of each supporting track's candidate nearest the winner.
    let c = cands[ci].1;
    let mut nearest: Vec<Option<(f64, [f64; 2])>> = vec![None; n_tracks];
    for &(tj, o) in &cands {
        let r2 = (o[0] - c[0]).powi(2) + (o[1] - c[1]).powi(2);
        if r2 <= tol2 && nearest[tj].is_none_or(|(b, _)| r2 < b) {
            nearest[tj] = Some((r2, o));
        }
    }
    let picked: Vec<[f64; 2]> = nearest.into_iter().flatten().map(|x| x.1).collect();
    let n = picked.len() as f64;
    Some([picked.iter().map(|o| o[0]).sum::<f64>() / n, picked.iter().map(|o| o[1]).sum::<f64>() / n])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shared_shift_wins_over_wrong_pairings() {
        // Five tracks at depth 500 mm (2 px/mm), all moved by -20 mm in x; detections of the same
        // fruit plus two clutter boxes.
        let probes: Vec<MotionProbe> =
            (0..5).map(|k| MotionProbe { centre: [100.0 + 150.0 * k as f64, 300.0], px_per_mm: 2.0 }).collect();
        let mut dets: Vec<[f64; 2]> = probes.iter().map(|p| [p.centre[0] - 40.0, p.centre[1] + 2.0]).collect();
        dets.push([130.0, 330.0]);
        dets.push([420.0, 280.0]);
        let s = estimate_shift(&probes, &dets, 120.0, 6.0).unwrap();
        assert!((s[0] + 20.0).abs() < 1e-9 && (s[1] - 1.0).abs() < 1e-9, "{s:?}");
        // Nothing in reach: no estimate.
        assert!(estimate_shift(&probes, &[[5000.0, 0.0]], 120.0, 6.0).is_none());
    }
}
