//! Where the salient thing is: the sense-dependent centre `r(s)` of the
//! salience precision.

use crate::grid::PixelGrid;

/// Finds the centre of the salient feature in a sense (normalized image
/// coordinates) and differentiates it.
pub trait SalienceLocator: Send + Sync {
    /// The centre, or `None` when nothing salient is in the sense.
    fn locate(&self, sense: &[f64]) -> Option<[f64; 2]>;
    /// [`locate`](Self::locate) with the caller's reusable index scratch
    /// (the same value; no allocation once the scratch is sized).
    fn locate_with(&self, sense: &[f64], scratch: &mut Vec<usize>) -> Option<[f64; 2]> {
        let _ = scratch;
        self.locate(sense)
    }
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
        let mut buf = Vec::new();
        let found = self.scan(sense, &mut buf, true)?;
        Some(RedRegion {
            cells: found.cells(&buf).to_vec(),
            mass: found.mass,
            centre: found.centre,
        })
    }

    /// The flood fill of [`region`](Self::region) on a reused buffer (grown
    /// to `4 * cells` once): mass and centre of the largest region and, when
    /// `keep_cells`, where its cells are in `buf` (same values and order as
    /// `region`).
    fn scan(&self, sense: &[f64], buf: &mut Vec<usize>, keep_cells: bool) -> Option<Found> {
        let n = self.grid.cells();
        if sense.len() != 3 * n {
            return None;
        }
        let threshold = self.threshold;
        let red = |c: usize| self.redness(sense, c).0 > threshold;
        let first = (0..n).find(|&c| red(c))?;
        if buf.len() < 4 * n {
            buf.resize(4 * n, 0);
        }
        let (w, h) = (self.grid.width(), self.grid.height());
        let (label, rest) = buf.split_at_mut(n);
        let (stack, regions) = rest.split_at_mut(n);
        label.iter_mut().for_each(|l| *l = 0);
        let mut best: Option<Found> = None;
        // Cells of the region being filled go to regions[cur * n..], the
        // best region's stay in the other half.
        let mut cur = 0;
        for start in first..n {
            if label[start] != 0 || !red(start) {
                continue;
            }
            let (mut mass, mut su, mut sv) = (0.0, 0.0, 0.0);
            let mut len = 0;
            let mut top = 0;
            label[start] = 1;
            stack[top] = start;
            top += 1;
            while top > 0 {
                top -= 1;
                let c = stack[top];
                let r = self.redness(sense, c).0;
                let (u, v) = self.grid.coords(c);
                if keep_cells {
                    regions[cur * n + len] = c;
                }
                len += 1;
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
                        if label[nb] == 0 && red(nb) {
                            label[nb] = 1;
                            stack[top] = nb;
                            top += 1;
                        }
                    }
                }
            }
            if best.as_ref().is_none_or(|b| mass > b.mass) {
                best = Some(Found {
                    mass,
                    centre: [su / mass, sv / mass],
                    cells_at: 2 * n + cur * n,
                    len,
                });
                cur = 1 - cur;
            }
        }
        best
    }

    /// [`scan`](Self::scan) on this thread's reused buffer.
    fn scan_reused<T>(
        &self,
        sense: &[f64],
        keep_cells: bool,
        then: impl FnOnce(Option<Found>, &[usize]) -> T,
    ) -> T {
        FILL.with(|cell| match cell.try_borrow_mut() {
            Ok(mut buf) => {
                let found = self.scan(sense, &mut buf, keep_cells);
                then(found, &buf)
            }
            Err(_) => {
                let mut buf = Vec::new();
                let found = self.scan(sense, &mut buf, keep_cells);
                then(found, &buf)
            }
        })
    }
}

/// What [`RedRegionCentroid::scan`] found.
struct Found {
    mass: f64,
    centre: [f64; 2],
    cells_at: usize,
    len: usize,
}

impl Found {
    fn cells<'a>(&self, buf: &'a [usize]) -> &'a [usize] {
        &buf[self.cells_at..self.cells_at + self.len]
    }
}

thread_local! {
    /// Flood-fill buffer of `locate` / `locate_vjp` (callers with their own
    /// scratch use `locate_with`).
    static FILL: std::cell::RefCell<Vec<usize>> = const { std::cell::RefCell::new(Vec::new()) };
}

impl SalienceLocator for RedRegionCentroid {
    fn locate(&self, sense: &[f64]) -> Option<[f64; 2]> {
        self.scan_reused(sense, false, |found, _| found.map(|f| f.centre))
    }
    fn locate_with(&self, sense: &[f64], scratch: &mut Vec<usize>) -> Option<[f64; 2]> {
        self.scan(sense, scratch, false).map(|f| f.centre)
    }
    fn locate_vjp(&self, sense: &[f64], g: [f64; 2], out: &mut [f64]) {
        let n = self.grid.cells();
        self.scan_reused(sense, true, |found, buf| {
            let Some(found) = found else {
                return;
            };
            let (mass, centre) = (found.mass, found.centre);
            for &c in found.cells(buf) {
                let (u, v) = self.grid.coords(c);
                let d = (g[0] * (u - centre[0]) + g[1] * (v - centre[1])) / mass;
                let (_, [dg, db]) = self.redness(sense, c);
                out[c] += d;
                out[n + c] += dg * d;
                out[2 * n + c] += db * d;
            }
        })
    }
}

impl<L: SalienceLocator + ?Sized> SalienceLocator for Box<L> {
    fn locate(&self, sense: &[f64]) -> Option<[f64; 2]> {
        (**self).locate(sense)
    }
    fn locate_with(&self, sense: &[f64], scratch: &mut Vec<usize>) -> Option<[f64; 2]> {
        (**self).locate_with(sense, scratch)
    }
    fn locate_vjp(&self, sense: &[f64], g: [f64; 2], out: &mut [f64]) {
        (**self).locate_vjp(sense, g, out)
    }
    fn depends_on_sense(&self) -> bool {
        (**self).depends_on_sense()
    }
}
