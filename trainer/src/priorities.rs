//! Replay priorities: draw buffer rows in proportion to a weight each row carries, as
//! proportional prioritised replay does (Schaul et al., "Prioritized Experience Replay", ICLR
//! 2016). A Fenwick tree over the rows' weights: setting one row's weight and drawing one row
//! each take O(log n), so a batch costs a few microseconds at the calendar buffer's 400,000
//! rows.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// Non-negative weights of `capacity` rows; rows never set weigh 0 and are never drawn.
pub struct Priorities {
    /// Each row's weight as last set (the tree below holds their partial sums).
    weights: Vec<f64>,
    /// Fenwick tree, 1-based: `tree[i]` sums the weights of rows `(i - lowbit(i), i]`.
    tree: Vec<f64>,
    /// Rows in use: one past the highest row set (the mean is over them).
    set: usize,
}

impl Priorities {
    pub fn new(capacity: usize) -> Self {
        Self {
            weights: vec![0.0; capacity],
            tree: vec![0.0; capacity + 1],
            set: 0,
        }
    }

    /// Give `row` the weight `weight` (negative, NaN or infinite counts as 0, so the total
    /// stays a finite sum).
    pub fn set(&mut self, row: usize, weight: f64) {
        let weight = if weight.is_finite() && weight > 0.0 {
            weight
        } else {
            0.0
        };
        // The buffer fills its rows in order, so the rows in use are those below the highest set.
        self.set = self.set.max(row + 1);
        let delta = weight - self.weights[row];
        self.weights[row] = weight;
        let mut i = row + 1;
        while i < self.tree.len() {
            self.tree[i] += delta;
            i += i & i.wrapping_neg();
        }
    }

    /// The sum of every row's weight.
    pub fn total(&self) -> f64 {
        let (mut i, mut sum) = (self.weights.len(), 0.0);
        while i > 0 {
            sum += self.tree[i];
            i -= i & i.wrapping_neg();
        }
        sum
    }

    /// The mean weight of the rows set so far (1 before any): what a new row enters with, so
    /// it is drawn about as often as a typical one until its own weight is known.
    pub fn mean(&self) -> f64 {
        if self.set == 0 {
            1.0
        } else {
            self.total() / self.set as f64
        }
    }

    /// One row, drawn with probability weight / total; `None` when every weight is 0.
    pub fn draw(&self, rng: &mut ChaCha8Rng) -> Option<usize> {
        let total = self.total();
        if total <= 0.0 {
            return None;
        }
        let mut target = rng.random_range(0.0..total);
        // Descend the tree: the largest prefix whose sum stays at or below the target.
        let mut position = 0;
        let mut step = (self.weights.len()).next_power_of_two();
        while step > 0 {
            let next = position + step;
            if next < self.tree.len() && self.tree[next] <= target {
                target -= self.tree[next];
                position = next;
            }
            step /= 2;
        }
        // `position` rows lie wholly below the target: the draw is the next one. Rounding in
        // the partial sums can land on a row of weight 0 or past the last; step back to the
        // nearest row that weighs something.
        let row = position.min(self.weights.len() - 1);
        (0..=row).rev().find(|&r| self.weights[r] > 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn draws_follow_the_weights() {
        let mut p = Priorities::new(10);
        let weights = [0.0, 1.0, 0.0, 3.0, 0.5, 0.0, 0.0, 2.0, 0.0, 0.0];
        for (row, &w) in weights.iter().enumerate() {
            p.set(row, w);
        }
        assert!((p.total() - 6.5).abs() < 1e-12);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut counts = [0usize; 10];
        let n = 200_000;
        for _ in 0..n {
            counts[p.draw(&mut rng).unwrap()] += 1;
        }
        for (row, &w) in weights.iter().enumerate() {
            let share = counts[row] as f64 / n as f64;
            assert!(
                (share - w / 6.5).abs() < 0.005,
                "row {row}: drawn {share}, weight share {}",
                w / 6.5
            );
        }
    }

    #[test]
    fn resetting_a_weight_moves_the_sum_and_the_draws() {
        let mut p = Priorities::new(5);
        p.set(2, 4.0);
        p.set(4, 1.0);
        p.set(2, 0.0);
        assert!((p.total() - 1.0).abs() < 1e-12);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..1000 {
            assert_eq!(p.draw(&mut rng), Some(4));
        }
        p.set(4, f64::NAN);
        p.set(3, f64::INFINITY);
        assert_eq!(p.total(), 0.0);
        assert_eq!(p.draw(&mut rng), None);
    }

    #[test]
    fn a_new_row_enters_at_the_mean_of_the_rows_set() {
        let mut p = Priorities::new(8);
        assert_eq!(p.mean(), 1.0);
        p.set(0, 2.0);
        p.set(1, 4.0);
        assert!((p.mean() - 3.0).abs() < 1e-12);
        // A row set to 0 still counts: it was seen, and its regret was nothing.
        p.set(2, 0.0);
        assert!((p.mean() - 2.0).abs() < 1e-12);
    }
}
