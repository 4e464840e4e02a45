//! Formation slots: where each drone flies relative to the swarm's centroid.

/// The paper's 9-drone offsets (metres, at the paper's 0.5 m scale): the centre, an inner square
/// at (±0.5, ±0.5) and an outer one at (±0.95, ±0.95).
const PAPER_NINE: [[f64; 2]; 9] = [
    [0.0, 0.0],
    [0.5, 0.5],
    [-0.5, 0.5],
    [-0.5, -0.5],
    [0.5, -0.5],
    [0.95, 0.95],
    [-0.95, 0.95],
    [-0.95, -0.95],
    [0.95, -0.95],
];

/// Ratio of the grid spacing to `spacing_m` for sizes other than 9: the paper's centre-to-inner
/// distance, 0.707 m at the 0.5 m scale.
const GRID_RATIO: f64 = 1.4;

/// `n` horizontal offsets (metres) with zero mean. Slot 0 is the most central one; slots are
/// ordered by distance from it. For 9 drones these are the paper's offsets scaled by
/// `spacing_m / 0.5`; otherwise a square grid filled outward from the centre.
pub fn slots(n: usize, spacing_m: f64) -> Vec<[f64; 2]> {
    let mut out: Vec<[f64; 2]> = if n == 9 {
        let k = spacing_m / 0.5;
        PAPER_NINE.iter().map(|[x, y]| [x * k, y * k]).collect()
    } else {
        let g = GRID_RATIO * spacing_m;
        let r = (n as f64).sqrt().ceil() as i64 + 1;
        let mut cells: Vec<(i64, i64)> = (-r..=r)
            .flat_map(|i| (-r..=r).map(move |j| (i, j)))
            .collect();
        cells.sort_by(|a, b| {
            let key = |&(i, j): &(i64, i64)| (i * i + j * j, (j as f64).atan2(i as f64));
            let (da, aa) = key(a);
            let (db, ab) = key(b);
            da.cmp(&db).then(aa.total_cmp(&ab))
        });
        cells
            .into_iter()
            .take(n)
            .map(|(i, j)| [i as f64 * g, j as f64 * g])
            .collect()
    };
    let mean = out.iter().fold([0.0, 0.0], |m, p| {
        [m[0] + p[0] / n as f64, m[1] + p[1] / n as f64]
    });
    for p in &mut out {
        p[0] -= mean[0];
        p[1] -= mean[1];
    }
    out
}

/// Distance between two offsets, metres.
pub fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nine_drones_take_the_papers_offsets() {
        let s = slots(9, 0.5);
        assert_eq!(s[0], [0.0, 0.0]);
        assert!(s.contains(&[0.95, -0.95]));
        assert!(s.contains(&[-0.5, 0.5]));
    }

    #[test]
    fn other_sizes_are_centred_and_distinct() {
        for n in [3, 5, 12, 30, 50] {
            let s = slots(n, 0.5);
            assert_eq!(s.len(), n);
            let mean: f64 = s.iter().map(|p| p[0] + p[1]).sum::<f64>() / n as f64;
            assert!(mean.abs() < 1e-9);
            for i in 0..n {
                for j in 0..i {
                    assert!(distance(s[i], s[j]) >= 0.69, "slots {i} and {j} too close");
                }
            }
        }
    }
}
