//! Continuous piecewise-linear functions on a closed interval: the value functions of the
//! optimum's dynamic program (`dp.rs`), with the three operations its backward pass needs —
//! the minimum over a sliding window plus a linear term (one linear piece of an interval's
//! cost), the lower envelope of several functions, and restriction to bounds.
//!
//! Every operation is exact up to round-off: a minimum of linear functions is evaluated at its
//! breakpoints and at the crossings of its lines, so linear interpolation between the points it
//! returns is the function itself, not an approximation.

/// Two abscissae (kWh) closer than this are one point.
pub const X_TOLERANCE: f64 = 1e-9;

/// A continuous piecewise-linear function, by its breakpoints: `xs` strictly increasing
/// (a single point is a function on a one-point domain), `ys` the values there.
#[derive(Clone, Debug, PartialEq)]
pub struct Pwl {
    xs: Vec<f64>,
    ys: Vec<f64>,
}

impl Pwl {
    /// The constant `y` on `[lo, hi]` (`lo <= hi`).
    pub fn constant(lo: f64, hi: f64, y: f64) -> Self {
        Self::from_points(vec![(lo, y), (hi, y)])
    }

    /// From points sorted by `x`; points closer than `X_TOLERANCE` merge (the lower value
    /// stays), and points on a straight line between their neighbours are dropped.
    pub fn from_points(points: Vec<(f64, f64)>) -> Self {
        let mut xs: Vec<f64> = Vec::with_capacity(points.len());
        let mut ys: Vec<f64> = Vec::with_capacity(points.len());
        for (x, y) in points {
            debug_assert!(x.is_finite() && y.is_finite(), "({x}, {y})");
            match xs.last() {
                Some(&last) if x - last <= X_TOLERANCE => {
                    debug_assert!(x >= last - X_TOLERANCE, "points must be sorted");
                    let end = ys.len() - 1;
                    ys[end] = ys[end].min(y);
                }
                _ => {
                    // Drop the previous point if it lies on the line from its predecessor to this one.
                    let n = xs.len();
                    if n >= 2 && collinear((xs[n - 2], ys[n - 2]), (xs[n - 1], ys[n - 1]), (x, y)) {
                        xs[n - 1] = x;
                        ys[n - 1] = y;
                    } else {
                        xs.push(x);
                        ys.push(y);
                    }
                }
            }
        }
        assert!(!xs.is_empty(), "a function needs at least one point");
        Self { xs, ys }
    }

    pub fn domain(&self) -> (f64, f64) {
        (self.xs[0], self.xs[self.xs.len() - 1])
    }

    /// The breakpoints `(x, y)`.
    pub fn points(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.xs.iter().copied().zip(self.ys.iter().copied())
    }

    pub fn len(&self) -> usize {
        self.xs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.xs.is_empty()
    }

    /// The value at `x`; `None` outside the domain (by more than `X_TOLERANCE`).
    pub fn eval(&self, x: f64) -> Option<f64> {
        let (lo, hi) = self.domain();
        if x < lo - X_TOLERANCE || x > hi + X_TOLERANCE {
            return None;
        }
        let x = x.clamp(lo, hi);
        let i = self.xs.partition_point(|&b| b < x);
        Some(if i == 0 {
            self.ys[0]
        } else if i == self.xs.len() {
            self.ys[i - 1]
        } else {
            let (x0, x1, y0, y1) = (self.xs[i - 1], self.xs[i], self.ys[i - 1], self.ys[i]);
            y0 + (y1 - y0) * (x - x0) / (x1 - x0)
        })
    }

    /// `M(e) = min { s d + f(e + d) : d in [a, b], e + d in dom f }`: the best of moving the
    /// state by `d` at cost `s d` from `e`. Defined on `[lo - b, hi - a]`.
    pub fn window_min(&self, s: f64, a: f64, b: f64) -> Self {
        debug_assert!(a <= b);
        let (lo, hi) = self.domain();
        let (from, to) = (lo - b, hi - a);
        let w = |x: f64| self.eval(x).unwrap() + s * x;
        // The window's ends, clamped to the domain: W there is linear between cuts.
        let left = |e: f64| (e + a).clamp(lo, hi);
        let right = |e: f64| (e + b).clamp(lo, hi);
        let mut cuts: Vec<f64> = self.xs.iter().flat_map(|&x| [x - a, x - b]).collect();
        cuts.extend([from, to]);
        let cuts = sorted_within(cuts, from, to);
        let mut points = Vec::with_capacity(2 * cuts.len());
        for pair in cuts.windows(2) {
            let (u, v) = (pair[0], pair[1]);
            let mid = 0.5 * (u + v);
            // Breakpoints strictly inside the window on (u, v): their least W is a constant.
            let (l, r) = (left(mid), right(mid));
            let inner = self
                .points()
                .filter(|&(x, _)| x > l && x < r)
                .map(|(x, y)| y + s * x)
                .fold(f64::INFINITY, f64::min);
            let mut lines = vec![
                (w(left(u)) - s * u, w(left(v)) - s * v),
                (w(right(u)) - s * u, w(right(v)) - s * v),
            ];
            if inner.is_finite() {
                lines.push((inner - s * u, inner - s * v));
            }
            envelope_on(u, v, &lines, &mut points);
        }
        if cuts.len() == 1 {
            let u = cuts[0];
            points.push((u, w(left(u)).min(w(right(u))) - s * u));
        }
        Self::from_points(points)
    }

    /// The pointwise minimum of functions whose domains together form one interval. It must be
    /// continuous: where a part's domain ends inside another's, that part is not the lower
    /// there (the DP's moves share their edge states, so their minimum is).
    pub fn lower_envelope(parts: &[Pwl]) -> Self {
        let from = parts
            .iter()
            .map(|p| p.domain().0)
            .fold(f64::INFINITY, f64::min);
        let to = parts
            .iter()
            .map(|p| p.domain().1)
            .fold(f64::NEG_INFINITY, f64::max);
        let cuts = sorted_within(
            parts.iter().flat_map(|p| p.xs.iter().copied()).collect(),
            from,
            to,
        );
        let mut points = Vec::with_capacity(2 * cuts.len());
        for pair in cuts.windows(2) {
            let (u, v) = (pair[0], pair[1]);
            let lines: Vec<(f64, f64)> = parts
                .iter()
                .filter(|p| {
                    let (lo, hi) = p.domain();
                    lo <= u + X_TOLERANCE && v <= hi + X_TOLERANCE
                })
                .map(|p| (p.eval(u).unwrap(), p.eval(v).unwrap()))
                .collect();
            debug_assert!(!lines.is_empty(), "domains leave a gap at [{u}, {v}]");
            envelope_on(u, v, &lines, &mut points);
        }
        if cuts.len() == 1 {
            let y = parts
                .iter()
                .filter_map(|p| p.eval(cuts[0]))
                .fold(f64::INFINITY, f64::min);
            points.push((cuts[0], y));
        }
        Self::from_points(points)
    }

    /// `f + c`.
    pub fn plus(mut self, c: f64) -> Self {
        self.ys.iter_mut().for_each(|y| *y += c);
        self
    }

    /// The function on `[lo, hi] ∩ dom`; `None` where they do not meet.
    pub fn restrict(&self, lo: f64, hi: f64) -> Option<Self> {
        let (from, to) = self.domain();
        let (lo, hi) = (lo.max(from), hi.min(to));
        if lo > hi + X_TOLERANCE {
            return None;
        }
        let hi = hi.max(lo);
        let mut points = vec![(lo, self.eval(lo)?)];
        points.extend(self.points().filter(|&(x, _)| x > lo && x < hi));
        points.push((hi, self.eval(hi)?));
        Some(Self::from_points(points))
    }

    /// `g(e) = cost(e) + f(next(e))` on `[lo, hi]`, for `next` non-decreasing and linear
    /// between the `kinks`, with `next([lo, hi])` inside the domain (the caller's duty), and
    /// `cost` linear between the same kinks.
    pub fn compose(
        &self,
        lo: f64,
        hi: f64,
        kinks: &[f64],
        next: impl Fn(f64) -> f64,
        cost: impl Fn(f64) -> f64,
    ) -> Self {
        let mut pieces = vec![lo];
        pieces.extend(kinks.iter().copied().filter(|&k| k > lo && k < hi));
        pieces.push(hi);
        let mut cuts = pieces.clone();
        // Preimages of the breakpoints under each linear piece of `next`.
        for piece in pieces.windows(2) {
            let (u, v) = (piece[0], piece[1]);
            let (nu, nv) = (next(u), next(v));
            if nv - nu > X_TOLERANCE {
                cuts.extend(self.xs.iter().map(|&x| u + (x - nu) * (v - u) / (nv - nu)));
            }
        }
        let points = sorted_within(cuts, lo, hi)
            .into_iter()
            .map(|e| {
                (
                    e,
                    cost(e) + self.eval(next(e)).expect("next(e) inside the domain"),
                )
            })
            .collect();
        Self::from_points(points)
    }
}

/// The lower envelope on `[u, v]` of lines given by their values at `u` and `v`: its points
/// at `u`, at every crossing inside, and at `v` (a minimum of lines is linear between them).
fn envelope_on(u: f64, v: f64, lines: &[(f64, f64)], out: &mut Vec<(f64, f64)>) {
    let at = |s: f64| {
        lines
            .iter()
            .map(|&(yu, yv)| yu + (yv - yu) * s)
            .fold(f64::INFINITY, f64::min)
    };
    let mut crossings = vec![0.0, 1.0];
    for (i, &(au, av)) in lines.iter().enumerate() {
        for &(bu, bv) in &lines[i + 1..] {
            let (du, dv) = (au - bu, av - bv);
            if du * dv < 0.0 {
                crossings.push(du / (du - dv));
            }
        }
    }
    crossings.sort_by(f64::total_cmp);
    for &s in &crossings {
        out.push((u + (v - u) * s, at(s)));
    }
}

/// `values` strictly inside `[from, to]` plus both ends, sorted, near-duplicates removed.
fn sorted_within(mut values: Vec<f64>, from: f64, to: f64) -> Vec<f64> {
    values.retain(|&x| x > from + X_TOLERANCE && x < to - X_TOLERANCE);
    values.push(from);
    values.push(to);
    values.sort_by(f64::total_cmp);
    values.dedup_by(|b, a| *b - *a <= X_TOLERANCE);
    values
}

/// `b` lies on the segment from `a` to `c` (to round-off in value).
fn collinear(a: (f64, f64), b: (f64, f64), c: (f64, f64)) -> bool {
    let on_line = a.1 + (c.1 - a.1) * (b.0 - a.0) / (c.0 - a.0);
    (b.1 - on_line).abs() <= 1e-12 * (1.0 + b.1.abs().max(a.1.abs()).max(c.1.abs()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A random non-convex function on `[lo, hi]` with `n` pieces.
    fn random_pwl(rng: &mut ChaCha8Rng, lo: f64, hi: f64, n: usize) -> Pwl {
        let mut xs: Vec<f64> = (0..n - 1).map(|_| rng.random_range(lo..hi)).collect();
        xs.extend([lo, hi]);
        xs.sort_by(f64::total_cmp);
        Pwl::from_points(
            xs.into_iter()
                .map(|x| (x, rng.random_range(-5.0..5.0)))
                .collect(),
        )
    }

    /// The window minimum by brute force over a fine grid of moves (plus the window's ends).
    fn window_min_sampled(f: &Pwl, s: f64, a: f64, b: f64, e: f64) -> f64 {
        let (lo, hi) = f.domain();
        let (from, to) = ((e + a).max(lo), (e + b).min(hi));
        (0..=4000)
            .map(|k| from + (to - from) * k as f64 / 4000.0)
            .chain(f.points().map(|(x, _)| x).filter(|&x| x >= from && x <= to))
            .map(|x| s * (x - e) + f.eval(x).unwrap())
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn window_min_equals_brute_force_on_non_convex_functions() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for case in 0..200 {
            let f = random_pwl(&mut rng, 0.0, 10.0, 2 + case % 9);
            let s = rng.random_range(-3.0..3.0);
            let a = rng.random_range(-4.0..1.0);
            let b = a + if case % 10 == 0 {
                0.0
            } else {
                rng.random_range(0.0..4.0)
            };
            let m = f.window_min(s, a, b);
            assert_eq!(m.domain(), (-b, 10.0 - a), "case {case}");
            for k in 0..=50 {
                let e = -b + (10.0 - a + b) * k as f64 / 50.0;
                let exact = m.eval(e).unwrap();
                let sampled = window_min_sampled(&f, s, a, b, e);
                // The sampled minimum can only be higher, by at most one grid step's change.
                assert!(
                    exact <= sampled + 1e-9 && sampled - exact <= 0.05,
                    "case {case}, e = {e}: exact {exact}, sampled {sampled}"
                );
            }
        }
    }

    #[test]
    fn lower_envelope_is_the_pointwise_minimum() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for case in 0..100 {
            let f = random_pwl(&mut rng, 0.0, 10.0, 2 + case % 5);
            // A part on [4, 6] that dips below f inside but not at its ends.
            let inner = random_pwl(&mut rng, 4.0, 6.0, 2 + case % 7);
            let mut points: Vec<(f64, f64)> = inner.points().collect();
            let n = points.len();
            points[0].1 = f.eval(4.0).unwrap() + 1.0;
            points[n - 1].1 = f.eval(6.0).unwrap() + 1.0;
            let g = Pwl::from_points(points);
            let h = Pwl::lower_envelope(&[f.clone(), g.clone()]);
            assert_eq!(h.domain(), (0.0, 10.0));
            for k in 0..=200 {
                let x = 10.0 * k as f64 / 200.0;
                let want = [f.eval(x), g.eval(x)]
                    .into_iter()
                    .flatten()
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    (h.eval(x).unwrap() - want).abs() < 1e-9,
                    "case {case}, x = {x}"
                );
            }
        }
    }

    #[test]
    fn compose_follows_a_map_that_stops_at_a_limit() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let f = random_pwl(&mut rng, 2.0, 10.0, 8);
        let next = |e: f64| (e + 3.0).min(10.0);
        let cost = |e: f64| 0.5 * (next(e) - e);
        let g = f.compose(0.0, 10.0, &[7.0], next, cost);
        for k in 0..=100 {
            let e = 10.0 * k as f64 / 100.0;
            let want = cost(e) + f.eval(next(e)).unwrap();
            assert!((g.eval(e).unwrap() - want).abs() < 1e-9, "e = {e}");
        }
    }

    #[test]
    fn restrict_and_collinear_points() {
        let f = Pwl::from_points(vec![(0.0, 0.0), (1.0, 1.0), (2.0, 2.0), (3.0, 0.0)]);
        assert_eq!(f.len(), 3, "(1, 1) lies on the line from (0, 0) to (2, 2)");
        let r = f.restrict(0.5, 2.5).unwrap();
        assert_eq!(r.domain(), (0.5, 2.5));
        assert_eq!(r.eval(2.5), Some(1.0));
        assert!(f.restrict(4.0, 5.0).is_none());
        assert_eq!(f.eval(3.0 + 1e-3), None);
    }
}
