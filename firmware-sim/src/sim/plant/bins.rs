//! Uniform bins of one continuous coordinate: the building block of the cell discretizations of
//! the continuous plants.

/// `n` equal bins over `[lo, hi)`; a value outside is clamped into the first or the last bin.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bins {
    /// Lower end of the first bin.
    pub lo: f64,
    /// Upper end of the last bin.
    pub hi: f64,
    /// Number of bins (at least 1).
    pub n: u16,
}

impl Bins {
    /// `n` bins (at least one) over `[lo, hi)`.
    pub fn new(lo: f64, hi: f64, n: u16) -> Self {
        Bins {
            lo,
            hi,
            n: n.max(1),
        }
    }

    /// `n` bins over `[−max, max)`, for a velocity that can have either sign.
    pub fn symmetric(max: f64, n: u16) -> Self {
        Bins::new(-max, max, n)
    }

    /// Width of one bin.
    pub fn width(&self) -> f64 {
        (self.hi - self.lo) / f64::from(self.n)
    }

    /// The bin of `x`, clamped to `0..n` (NaN falls into bin 0).
    pub fn index(&self, x: f64) -> u16 {
        let i = libm::floor((x - self.lo) / self.width());
        if i >= f64::from(self.n - 1) {
            self.n - 1
        } else if i > 0.0 {
            i as u16
        } else {
            0
        }
    }

    /// The centre of bin `i`.
    pub fn center(&self, i: u16) -> f64 {
        self.lo + (f64::from(i) + 0.5) * self.width()
    }

    /// The value at fraction `t ∈ [0, 1)` across bin `i` (`t = 0.5` is the centre).
    pub fn at(&self, i: u16, t: f64) -> f64 {
        self.lo + (f64::from(i) + t) * self.width()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indices_clamp_and_centres_map_back() {
        let b = Bins::new(-2.0, 2.0, 4);
        assert_eq!(b.width(), 1.0);
        assert_eq!(b.index(-5.0), 0);
        assert_eq!(b.index(-1.5), 0);
        assert_eq!(b.index(-0.5), 1);
        assert_eq!(b.index(0.0), 2);
        assert_eq!(b.index(1.99), 3);
        assert_eq!(b.index(9.0), 3);
        assert_eq!(b.index(f64::NAN), 0);
        for i in 0..4 {
            assert_eq!(b.index(b.center(i)), i);
            assert_eq!(b.index(b.at(i, 0.01)), i);
            assert_eq!(b.index(b.at(i, 0.99)), i);
        }
        assert_eq!(Bins::new(0.0, 1.0, 0).n, 1);
    }
}
