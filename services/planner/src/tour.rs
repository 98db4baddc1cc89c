//! FindTour of Algorithm 2: a short open tour over the cluster centres of a layer, from a given
//! start: nearest neighbour, then improved by 2-opt and Or-opt moves until neither helps.

/// Length of the open path visiting `points` in `order`, metres.
#[must_use]
pub fn path_length(points: &[[f64; 2]], order: &[usize]) -> f64 {
    order
        .windows(2)
        .map(|w| dist(points[w[0]], points[w[1]]))
        .sum()
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// An open tour over `points` starting nearest to `from`: the visiting order (indices into
/// `points`). Deterministic: ties go to the lower index.
#[must_use]
pub fn find_tour(points: &[[f64; 2]], from: [f64; 2]) -> Vec<usize> {
    let n = points.len();
    if n == 0 {
        return Vec::new();
    }
    // Nearest neighbour from the point nearest `from`.
    let mut left: Vec<usize> = (0..n).collect();
    let mut order = Vec::with_capacity(n);
    let mut here = from;
    while !left.is_empty() {
        let (pos, _) = left
            .iter()
            .enumerate()
            .min_by(|a, b| dist(here, points[*a.1]).total_cmp(&dist(here, points[*b.1])))
            .expect("left is not empty");
        let next = left.remove(pos);
        here = points[next];
        order.push(next);
    }
    // The start is fixed (it is where the markers come from); the rest may move.
    let eps = 1e-12;
    loop {
        let mut improved = false;
        // 2-opt: reverse order[i..=j].
        for i in 1..n.saturating_sub(1) {
            for j in i + 1..n {
                let a = points[order[i - 1]];
                let b = points[order[i]];
                let c = points[order[j]];
                let before = dist(a, b) + order.get(j + 1).map_or(0.0, |&d| dist(c, points[d]));
                let after = dist(a, c) + order.get(j + 1).map_or(0.0, |&d| dist(b, points[d]));
                if after + eps < before {
                    order[i..=j].reverse();
                    improved = true;
                }
            }
        }
        // Or-opt: move a run of 1 to 3 stops elsewhere (its direction kept). Each move is
        // priced in O(1) from the edges it removes and adds, so a sweep is O(n²).
        for len in 1..=3 {
            let mut i = 1;
            while i + len <= n {
                let first = points[order[i]];
                let last = points[order[i + len - 1]];
                let prev = points[order[i - 1]];
                let next = order.get(i + len).map(|&k| points[k]);
                let gain = dist(prev, first) + next.map_or(0.0, |q| dist(last, q) - dist(prev, q));
                // `rest` is `order` without the run; rest[p] = order[p] for p < i, else
                // order[p + len].
                let rest = |p: usize| if p < i { order[p] } else { order[p + len] };
                let rest_len = n - len;
                let mut best: Option<(f64, usize)> = None;
                for at in 1..=rest_len {
                    if at == i {
                        continue; // where it already is
                    }
                    let a = points[rest(at - 1)];
                    let cost = if at < rest_len {
                        let b = points[rest(at)];
                        dist(a, first) + dist(last, b) - dist(a, b)
                    } else {
                        dist(a, first)
                    };
                    if cost + eps < gain && best.is_none_or(|(c, _)| cost < c) {
                        best = Some((cost, at));
                    }
                }
                if let Some((_, at)) = best {
                    let run: Vec<usize> = order[i..i + len].to_vec();
                    order.drain(i..i + len);
                    for (o, &k) in run.iter().enumerate() {
                        order.insert(at + o, k);
                    }
                    improved = true;
                }
                i += 1;
            }
        }
        if !improved {
            return order;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_is_walked_end_to_end() {
        let points: Vec<[f64; 2]> = [3.0, 0.0, 4.0, 1.0, 2.0]
            .iter()
            .map(|&x| [x, 0.0])
            .collect();
        let order = find_tour(&points, [-1.0, 0.0]);
        assert_eq!(order, [1, 3, 4, 0, 2]);
        assert!((path_length(&points, &order) - 4.0).abs() < 1e-12);
    }

    #[test]
    fn a_grid_tour_is_short_and_visits_everything_once() {
        // 6 x 6 centres 1 m apart: the best open tour is 35 m.
        let points: Vec<[f64; 2]> = (0..36)
            .map(|k| [f64::from(k % 6), f64::from(k / 6)])
            .collect();
        let order = find_tour(&points, [0.0, 0.0]);
        let mut seen = order.clone();
        seen.sort_unstable();
        assert_eq!(seen, (0..36).collect::<Vec<_>>());
        assert_eq!(order[0], 0, "starts nearest the markers");
        let l = path_length(&points, &order);
        assert!(l <= 35.0 * 1.1, "{l}");
        // Improving never lengthens nearest neighbour's tour, and the result is deterministic.
        assert_eq!(order, find_tour(&points, [0.0, 0.0]));
    }

    #[test]
    fn improvement_fixes_a_greedy_detour() {
        // Nearest neighbour from 0 goes right to 1 and 2.5, then all the way back to -1.5:
        // 1 + 1.5 + 4 = 6.5 m. Taking -1.5 first is 1.5 + 2.5 + 1.5 = 5.5 m.
        let points = [[0.0, 0.0], [1.0, 0.0], [-1.5, 0.0], [2.5, 0.0]];
        let order = find_tour(&points, [0.0, 0.0]);
        assert_eq!(order, [0, 2, 1, 3]);
        let l = path_length(&points, &order);
        assert!((l - 5.5).abs() < 1e-9, "{order:?}: {l}");
        assert!(find_tour(&[], [0.0, 0.0]).is_empty());
        assert_eq!(find_tour(&[[5.0, 5.0]], [0.0, 0.0]), [0]);
    }
}
