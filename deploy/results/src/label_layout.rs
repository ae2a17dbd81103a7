//! Where a figure's point labels go so that none covers another label or a point: each label
//! tries spots on rings around its point, nearest first, and takes the first that is free and
//! inside the plotting area. Labels pushed off their point get a leader line (`questions.png`,
//! where configurations of one agent sit a few pixels apart).

use std::ops::Range;

/// A box in pixels: left, top, width, height.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelBox {
    /// Left edge.
    pub x: i32,
    /// Top edge.
    pub y: i32,
    /// Width.
    pub w: i32,
    /// Height.
    pub h: i32,
}

impl PixelBox {
    fn overlaps(&self, other: &PixelBox, gap: i32) -> bool {
        self.x < other.x + other.w + gap
            && other.x < self.x + self.w + gap
            && self.y < other.y + other.h + gap
            && other.y < self.y + self.h + gap
    }

    fn inside(&self, xs: &Range<i32>, ys: &Range<i32>) -> bool {
        self.x >= xs.start
            && self.x + self.w <= xs.end
            && self.y >= ys.start
            && self.y + self.h <= ys.end
    }
}

/// A placed label: its box, and whether it sits away from its point (draw a leader line).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Placed {
    /// Where the label's text goes.
    pub at: PixelBox,
    /// The label is off its first ring: join it to its point with a line.
    pub leader: bool,
}

/// The radius of a drawn point, pixels: a label keeps this far from every point.
pub const MARK_RADIUS: i32 = 6;
/// Rings tried around a point, and the distance between them, pixels.
const RINGS: i32 = 14;
const RING_STEP: i32 = 13;
/// Directions tried on each ring, starting up and to the right (the old fixed spot).
const DIRECTIONS: [f64; 12] = [
    30.0, 0.0, 60.0, -30.0, 90.0, 150.0, 180.0, -60.0, 120.0, -90.0, -150.0, -120.0,
];
/// Space kept between two labels, pixels.
const GAP: i32 = 2;

/// A box for each label (`sizes[i]`: its text's width and height) beside point `marks[i]`
/// (pixels), in order: no box overlaps another, any point or anything in `avoid` (a legend),
/// all inside `xs` × `ys`, each as near its point as that allows. A label that finds no free
/// spot takes the first one.
pub fn place_labels(
    marks: &[(i32, i32)],
    sizes: &[(i32, i32)],
    avoid: &[PixelBox],
    xs: Range<i32>,
    ys: Range<i32>,
) -> Vec<Placed> {
    let points: Vec<PixelBox> = marks
        .iter()
        .map(|&(x, y)| PixelBox {
            x: x - MARK_RADIUS,
            y: y - MARK_RADIUS,
            w: 2 * MARK_RADIUS,
            h: 2 * MARK_RADIUS,
        })
        .collect();
    let mut placed: Vec<Placed> = Vec::with_capacity(marks.len());
    for (&(px, py), &(w, h)) in marks.iter().zip(sizes) {
        let spot = |ring: i32, degrees: f64| {
            let r = f64::from(MARK_RADIUS + 2 + ring * RING_STEP);
            let (sin, cos) = degrees.to_radians().sin_cos();
            let ax = px + (r * cos).round() as i32;
            let ay = py - (r * sin).round() as i32;
            // The box sits on the far side of its anchor, seen from the point.
            let x = if cos >= -1e-9 { ax } else { ax - w };
            let y = if sin > 0.5 {
                ay - h
            } else if sin < -0.5 {
                ay
            } else {
                ay - h / 2
            };
            PixelBox { x, y, w, h }
        };
        let free = |b: &PixelBox| {
            b.inside(&xs, &ys)
                && !points.iter().chain(avoid).any(|p| b.overlaps(p, 0))
                && !placed.iter().any(|q| b.overlaps(&q.at, GAP))
        };
        let found = (0..RINGS)
            .flat_map(|ring| DIRECTIONS.iter().map(move |&d| (ring, d)))
            .map(|(ring, d)| (ring, spot(ring, d)))
            .find(|(_, b)| free(b));
        placed.push(match found {
            Some((ring, at)) => Placed {
                at,
                leader: ring > 0,
            },
            None => Placed {
                at: spot(0, DIRECTIONS[0]),
                leader: false,
            },
        });
    }
    placed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crowded_points_get_labels_that_overlap_nothing() {
        // Nine configurations within a few pixels, as the persistent agents of the future-work
        // grid sit, and nine more spread out.
        let mut marks: Vec<(i32, i32)> = (0..9).map(|i| (700 + i * 3, 120 + (i % 3) * 2)).collect();
        marks.extend((0..9).map(|i| (100 + i * 60, 500 - i * 40)));
        let sizes = vec![(84, 14); marks.len()];
        let legend = PixelBox {
            x: 700,
            y: 500,
            w: 180,
            h: 60,
        };
        let placed = place_labels(&marks, &sizes, &[legend], 80..880, 40..560);
        assert_eq!(placed.len(), marks.len());
        for (i, a) in placed.iter().enumerate() {
            assert!(
                a.at.inside(&(80..880), &(40..560)),
                "label {i} leaves the plot"
            );
            assert!(!a.at.overlaps(&legend, 0), "label {i} is under the legend");
            for (j, b) in placed.iter().enumerate().skip(i + 1) {
                assert!(
                    !a.at.overlaps(&b.at, 0),
                    "labels {i} and {j} overlap: {a:?} {b:?}"
                );
            }
            for (j, &(x, y)) in marks.iter().enumerate() {
                let mark = PixelBox {
                    x: x - MARK_RADIUS,
                    y: y - MARK_RADIUS,
                    w: 2 * MARK_RADIUS,
                    h: 2 * MARK_RADIUS,
                };
                assert!(!a.at.overlaps(&mark, 0), "label {i} covers point {j}");
            }
        }
        // A lone point keeps its label beside it, to the right and a little up, with no leader.
        let lone = place_labels(&[(400, 300)], &[(60, 14)], &[], 0..900, 0..600);
        assert!(!lone[0].leader);
        let at = lone[0].at;
        assert!(at.x > 400 && at.x < 420 && at.y < 300 - at.h / 2, "{at:?}");
    }
}
