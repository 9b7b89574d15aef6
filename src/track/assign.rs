//! Optimal assignment (maximum total weight) by `pathfinding`'s Kuhn-Munkres, solved per connected
//! component of the pairs that may match: the optimum decomposes over components, and a drive-by's
//! components are small (one track and one box, mostly), so 50 fruit cost far less than one 50 x 50
//! problem.

use pathfinding::prelude::{Matrix, kuhn_munkres};

/// The pairs `(row, col)` of a maximum-weight one-to-one assignment among `edges` (row, col,
/// weight > 0) of a `rows` x `cols` table.
pub(crate) fn assign(rows: usize, cols: usize, edges: &[(usize, usize, i64)]) -> Vec<(usize, usize)> {
    // Union-find over rows (0..rows) and columns (rows..rows + cols).
    let mut parent: Vec<usize> = (0..rows + cols).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    for &(r, c, _) in edges {
        let (a, b) = (find(&mut parent, r), find(&mut parent, rows + c));
        if a != b {
            parent[a.max(b)] = a.min(b);
        }
    }
    // Edges by component root, in the order given (deterministic).
    let mut by_root: Vec<Vec<usize>> = vec![Vec::new(); rows + cols];
    for (k, &(r, _, _)) in edges.iter().enumerate() {
        let root = find(&mut parent, r);
        by_root[root].push(k);
    }
    let mut out = Vec::new();
    for comp in by_root.iter().filter(|c| !c.is_empty()) {
        if let [k] = comp[..] {
            out.push((edges[k].0, edges[k].1));
            continue;
        }
        out.extend(solve(edges, comp));
    }
    out.sort_unstable();
    out
}

/// Kuhn-Munkres on one component's edges.
fn solve(edges: &[(usize, usize, i64)], comp: &[usize]) -> Vec<(usize, usize)> {
    let mut rs: Vec<usize> = comp.iter().map(|&k| edges[k].0).collect();
    let mut cs: Vec<usize> = comp.iter().map(|&k| edges[k].1).collect();
    rs.sort_unstable();
    rs.dedup();
    cs.sort_unstable();
    cs.dedup();
    let t = rs.len() > cs.len();
    let (n, m) = if t { (cs.len(), rs.len()) } else { (rs.len(), cs.len()) };
    let mut w = Matrix::new(n, m, 0i64);
    for &k in comp {
        let (r, c, v) = edges[k];
        let (i, j) = (rs.binary_search(&r).unwrap_or(0), cs.binary_search(&c).unwrap_or(0));
        if t {
            w[(j, i)] = v;
        } else {
            w[(i, j)] = v;
        }
    }
    let (_, a) = kuhn_munkres(&w);
    a.iter()
        .enumerate()
        .filter(|&(i, &j)| w[(i, j)] > 0)
        .map(|(i, &j)| if t { (rs[j], cs[i]) } else { (rs[i], cs[j]) })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn components_give_the_global_optimum() {
        // Rows 0, 1 compete for columns 0, 1 (the greedy best pair 0-0 is not optimal); row 2 has
        // column 3 alone; row 3 nothing.
        let edges = [(0, 0, 10), (0, 1, 9), (1, 0, 8), (1, 1, 1), (2, 3, 5)];
        assert_eq!(assign(4, 4, &edges), vec![(0, 1), (1, 0), (2, 3)]);
        // More rows than columns in a component.
        assert_eq!(assign(3, 1, &[(0, 0, 1), (1, 0, 7), (2, 0, 3)]), vec![(1, 0)]);
        assert!(assign(2, 2, &[]).is_empty());
    }
}
