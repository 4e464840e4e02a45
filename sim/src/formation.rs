//! Formation slots: where each drone flies relative to the swarm's centroid.

use crate::config::FormationSpec;
use crate::rng::{Rand, Stream};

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
    let out: Vec<[f64; 2]> = if n == 9 {
        let k = spacing_m / 0.5;
        PAPER_NINE.iter().map(|[x, y]| [x * k, y * k]).collect()
    } else {
        grid(n, GRID_RATIO * spacing_m)
    };
    centred(out)
}

/// The offsets of `formation` (see [`slots`] for the paper's), centred, slot 0 the one nearest
/// the centre and the others by distance from it. `seed` places a random formation.
pub fn formation_slots(
    formation: FormationSpec,
    n: usize,
    spacing_m: f64,
    seed: u64,
) -> Vec<[f64; 2]> {
    let g = GRID_RATIO * spacing_m;
    let raw: Vec<[f64; 2]> = match formation {
        FormationSpec::Paper => return slots(n, spacing_m),
        FormationSpec::Grid => grid(n, g),
        FormationSpec::Circle => {
            let r = g / (2.0 * (std::f64::consts::PI / n.max(2) as f64).sin());
            (0..n)
                .map(|k| {
                    let a = std::f64::consts::TAU * k as f64 / n as f64;
                    [r * a.cos(), r * a.sin()]
                })
                .collect()
        }
        FormationSpec::Row => (0..n).map(|k| [k as f64 * g, 0.0]).collect(),
        FormationSpec::Vee => {
            let (c, s) = (
                VEE_HALF_ANGLE_DEG.to_radians().cos(),
                VEE_HALF_ANGLE_DEG.to_radians().sin(),
            );
            (0..n)
                .map(|k| {
                    let rank = k.div_ceil(2) as f64;
                    let side = if k % 2 == 1 { 1.0 } else { -1.0 };
                    [-rank * g * c, side * rank * g * s]
                })
                .collect()
        }
        FormationSpec::Random => random(n, g, seed),
    };
    let mut out = centred(raw);
    // Slot 0 nearest the centre, the rest by distance from it (ties by angle).
    let centre = out
        .iter()
        .copied()
        .min_by(|a, b| a[0].hypot(a[1]).total_cmp(&b[0].hypot(b[1])))
        .unwrap_or([0.0, 0.0]);
    out.sort_by(|a, b| {
        let key = |p: &[f64; 2]| {
            (
                distance(*p, centre),
                (p[1] - centre[1]).atan2(p[0] - centre[0]),
            )
        };
        let (da, aa) = key(a);
        let (db, ab) = key(b);
        da.total_cmp(&db).then(aa.total_cmp(&ab))
    });
    out
}

/// Half-angle of the V formation, degrees.
const VEE_HALF_ANGLE_DEG: f64 = 35.0;
/// Least distance between two drones of a random formation, in grid spacings.
const RANDOM_SEPARATION: f64 = 0.8;

/// A square grid of spacing `g` filled outward from the centre.
fn grid(n: usize, g: f64) -> Vec<[f64; 2]> {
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
}

/// `n` random points in a square with room for them (side `1.3 g √n`), no two closer than
/// [`RANDOM_SEPARATION`] `g`: drawn one at a time, a point too close to an earlier one is
/// drawn again, and the square grows a little when a point finds no room.
fn random(n: usize, g: f64, seed: u64) -> Vec<[f64; 2]> {
    let mut rng = Rand::new(seed, Stream::Formation);
    let mut side = 1.3 * g * (n as f64).sqrt();
    let min = RANDOM_SEPARATION * g;
    let mut out: Vec<[f64; 2]> = Vec::with_capacity(n);
    while out.len() < n {
        let mut placed = false;
        for _ in 0..200 {
            let p = [rng.uniform(0.0, side), rng.uniform(0.0, side)];
            if out.iter().all(|q| distance(p, *q) >= min) {
                out.push(p);
                placed = true;
                break;
            }
        }
        if !placed {
            side *= 1.05;
        }
    }
    out
}

/// The offsets shifted to zero mean.
fn centred(mut out: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    let n = out.len().max(1) as f64;
    let mean = out
        .iter()
        .fold([0.0, 0.0], |m, p| [m[0] + p[0] / n, m[1] + p[1] / n]);
    for p in &mut out {
        p[0] -= mean[0];
        p[1] -= mean[1];
    }
    out
}

/// Where each drone flies when the graph is built over `layout`: the layout itself, or, for a
/// graph that does not follow the formation, the layout's slots dealt out at random (the
/// central slot, where a hub or root flies, stays put).
pub fn flight_slots(layout: &[[f64; 2]], geometric: bool, seed: u64) -> Vec<[f64; 2]> {
    let mut out = layout.to_vec();
    if !geometric && out.len() > 2 {
        let mut rng = Rand::new(seed, Stream::Slots);
        rng.shuffle(&mut out[1..]);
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

    #[test]
    fn every_formation_is_centred_distinct_and_ordered_from_its_centre() {
        for f in FormationSpec::ALL {
            for n in [5, 9, 20, 50] {
                let s = formation_slots(f, n, 0.5, 3);
                assert_eq!(s.len(), n, "{f:?}");
                let mx = s.iter().map(|p| p[0]).sum::<f64>() / n as f64;
                let my = s.iter().map(|p| p[1]).sum::<f64>() / n as f64;
                assert!(mx.abs() < 1e-9 && my.abs() < 1e-9, "{f:?} {n}: not centred");
                for i in 0..n {
                    for j in 0..i {
                        // The random formation's least separation is 0.8 spacings (0.56 m).
                        assert!(
                            distance(s[i], s[j]) >= 0.55,
                            "{f:?} {n}: {i} and {j} too close"
                        );
                    }
                }
                let d0 = distance(s[0], [0.0, 0.0]);
                assert!(
                    s.iter().all(|p| distance(*p, [0.0, 0.0]) >= d0 - 1e-9),
                    "{f:?} {n}: slot 0 is not the most central"
                );
                let from0: Vec<f64> = s.iter().map(|p| distance(*p, s[0])).collect();
                assert!(
                    from0.windows(2).all(|w| w[0] <= w[1] + 1e-9),
                    "{f:?} {n}: order"
                );
            }
        }
    }

    #[test]
    fn each_formation_has_its_shape() {
        let g = 0.7;
        let row = formation_slots(FormationSpec::Row, 9, 0.5, 1);
        assert!(row.iter().all(|p| p[1].abs() < 1e-9));
        let xs: Vec<f64> = row.iter().map(|p| p[0]).collect();
        let span = xs.iter().cloned().fold(f64::MIN, f64::max)
            - xs.iter().cloned().fold(f64::MAX, f64::min);
        assert!((span - 8.0 * g).abs() < 1e-6, "row span {span}");

        let circle = formation_slots(FormationSpec::Circle, 12, 0.5, 1);
        let r = distance(circle[0], [0.0, 0.0]);
        assert!(
            circle
                .iter()
                .all(|p| (distance(*p, [0.0, 0.0]) - r).abs() < 1e-9)
        );

        // A V: the apex at one end, the arms symmetric about its axis.
        let vee = formation_slots(FormationSpec::Vee, 9, 0.5, 1);
        let my = vee.iter().map(|p| p[1]).sum::<f64>();
        assert!(my.abs() < 1e-9);
        let apex = vee
            .iter()
            .cloned()
            .max_by(|a, b| a[0].total_cmp(&b[0]))
            .unwrap();
        assert!(apex[1].abs() < 1e-9, "apex {apex:?}");

        // A random formation is placed by its seed.
        let a = formation_slots(FormationSpec::Random, 9, 0.5, 7);
        assert_eq!(a, formation_slots(FormationSpec::Random, 9, 0.5, 7));
        assert_ne!(a, formation_slots(FormationSpec::Random, 9, 0.5, 8));
    }

    #[test]
    fn a_graph_that_does_not_follow_the_formation_deals_its_slots_out() {
        let layout = formation_slots(FormationSpec::Grid, 16, 0.5, 1);
        assert_eq!(flight_slots(&layout, true, 5), layout);
        let dealt = flight_slots(&layout, false, 5);
        assert_eq!(dealt[0], layout[0], "the central slot stays");
        assert_ne!(dealt, layout);
        let mut a = dealt.clone();
        let mut b = layout.clone();
        a.sort_by(|x, y| x.partial_cmp(y).unwrap());
        b.sort_by(|x, y| x.partial_cmp(y).unwrap());
        assert_eq!(a, b, "the same slots, dealt out");
    }
}
