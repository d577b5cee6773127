//! Where the salient thing is: the sense-dependent centre `r(s)` of the
//! salience precision.

use crate::grid::PixelGrid;

/// Finds the centre of the salient feature in a sense (normalized image
/// coordinates) and differentiates it.
pub trait SalienceLocator: Send + Sync {
    /// The centre, or `None` when nothing salient is in the sense.
    fn locate(&self, sense: &[f64]) -> Option<[f64; 2]>;
    /// Adds `g^T d r / d s` to `out` (`sense.len()`); nothing when `locate`
    /// gives `None`.
    fn locate_vjp(&self, sense: &[f64], g: [f64; 2], out: &mut [f64]);
    /// True when the centre moves with the sense.
    fn depends_on_sense(&self) -> bool {
        true
    }
}

/// A fixed centre (the reference convention: the image centre, since the
/// reference's red detector never fired).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixedCentre(pub [f64; 2]);

impl SalienceLocator for FixedCentre {
    fn locate(&self, _sense: &[f64]) -> Option<[f64; 2]> {
        Some(self.0)
    }
    fn locate_vjp(&self, _sense: &[f64], _g: [f64; 2], _out: &mut [f64]) {}
    fn depends_on_sense(&self) -> bool {
        false
    }
}

/// `r(s)`: the centroid of the largest 8-connected red region of a
/// channel-first RGB image, each pixel weighted by its redness
/// `w = R - max(G, B)`; a pixel is red when `w > threshold`.
///
/// On an anti-aliased render of a flat red sphere on grey the redness of a
/// pixel equals the sphere's coverage of it, so the weighted centroid is the
/// centroid of the projected disk to sub-pixel accuracy. Within a fixed
/// region the centroid is differentiable in the pixel values:
/// `d r / d w_i = (x_i - r) / sum w`.
#[derive(Debug, Clone)]
pub struct RedRegionCentroid {
    grid: PixelGrid,
    threshold: f64,
}

/// Default redness threshold: a pixel at least 10% covered by pure red on
/// the grey background.
pub const REDNESS_THRESHOLD: f64 = 0.1;

/// The region found by [`RedRegionCentroid::region`].
#[derive(Debug, Clone, PartialEq)]
pub struct RedRegion {
    /// Cells of the region.
    pub cells: Vec<usize>,
    /// Sum of their redness.
    pub mass: f64,
    /// Weighted centroid in normalized coordinates.
    pub centre: [f64; 2],
}

impl RedRegionCentroid {
    /// A locator on `grid` (the image has 3 planes of `grid.cells()` values).
    pub fn new(grid: PixelGrid, threshold: f64) -> Self {
        Self { grid, threshold }
    }

    /// Redness of a cell and `d redness / d (G, B)`: at a tie `G = B` (every
    /// pixel of a red sphere on grey) `max` has no derivative; the symmetric
    /// choice `(-1/2, -1/2)` is the one central differences see.
    fn redness(&self, sense: &[f64], cell: usize) -> (f64, [f64; 2]) {
        let n = self.grid.cells();
        let (g, b) = (sense[n + cell], sense[2 * n + cell]);
        let r = sense[cell];
        if g == b {
            (r - g, [-0.5, -0.5])
        } else if g > b {
            (r - g, [-1.0, 0.0])
        } else {
            (r - b, [0.0, -1.0])
        }
    }

    /// The largest red region (by redness mass), if any.
    pub fn region(&self, sense: &[f64]) -> Option<RedRegion> {
        let n = self.grid.cells();
        if sense.len() != 3 * n {
            return None;
        }
        let (w, h) = (self.grid.width(), self.grid.height());
        let mut label = vec![usize::MAX; n];
        let mut best: Option<RedRegion> = None;
        let mut stack = Vec::new();
        for start in 0..n {
            if label[start] != usize::MAX || self.redness(sense, start).0 <= self.threshold {
                continue;
            }
            let mut cells = Vec::new();
            let (mut mass, mut su, mut sv) = (0.0, 0.0, 0.0);
            label[start] = start;
            stack.push(start);
            while let Some(c) = stack.pop() {
                let r = self.redness(sense, c).0;
                let (u, v) = self.grid.coords(c);
                cells.push(c);
                mass += r;
                su += r * u;
                sv += r * v;
                let (col, row) = ((c % w) as isize, (c / w) as isize);
                for dr in -1..=1isize {
                    for dc in -1..=1isize {
                        let (rr, cc) = (row + dr, col + dc);
                        if rr < 0 || cc < 0 || rr >= h as isize || cc >= w as isize {
                            continue;
                        }
                        let nb = rr as usize * w + cc as usize;
                        if label[nb] == usize::MAX && self.redness(sense, nb).0 > self.threshold {
                            label[nb] = start;
                            stack.push(nb);
                        }
                    }
                }
            }
            if best.as_ref().is_none_or(|b| mass > b.mass) {
                best = Some(RedRegion {
                    cells,
                    mass,
                    centre: [su / mass, sv / mass],
                });
            }
        }
        best
    }
}

impl SalienceLocator for RedRegionCentroid {
    fn locate(&self, sense: &[f64]) -> Option<[f64; 2]> {
        self.region(sense).map(|r| r.centre)
    }
    fn locate_vjp(&self, sense: &[f64], g: [f64; 2], out: &mut [f64]) {
        let Some(region) = self.region(sense) else {
            return;
        };
        let n = self.grid.cells();
        for &c in &region.cells {
            let (u, v) = self.grid.coords(c);
            let d = (g[0] * (u - region.centre[0]) + g[1] * (v - region.centre[1])) / region.mass;
            let (_, [dg, db]) = self.redness(sense, c);
            out[c] += d;
            out[n + c] += dg * d;
            out[2 * n + c] += db * d;
        }
    }
}

impl<L: SalienceLocator + ?Sized> SalienceLocator for Box<L> {
    fn locate(&self, sense: &[f64]) -> Option<[f64; 2]> {
        (**self).locate(sense)
    }
    fn locate_vjp(&self, sense: &[f64], g: [f64; 2], out: &mut [f64]) {
        (**self).locate_vjp(sense, g, out)
    }
    fn depends_on_sense(&self) -> bool {
        (**self).depends_on_sense()
    }
}
