//! Bounded, deterministic thinning of a stream of unknown length for plotting.

/// Keeps every `stride`-th item, doubling the stride (and dropping every other kept item)
/// whenever the buffer would exceed its bound; the last item is always kept, so a plot
/// reaches the end of the run. At most `max` items, evenly spaced in stream order.
#[derive(Debug, Clone)]
pub struct Decimator<T> {
    max: usize,
    stride: usize,
    seen: usize,
    kept: Vec<T>,
    last: Option<T>,
}

impl<T: Clone> Decimator<T> {
    /// `max` is at least 2 (the first and the last item).
    pub fn new(max: usize) -> Self {
        Self {
            max: max.max(2),
            stride: 1,
            seen: 0,
            kept: Vec::new(),
            last: None,
        }
    }

    pub fn push(&mut self, item: T) {
        if self.seen.is_multiple_of(self.stride) {
            self.kept.push(item);
            self.last = None;
            if self.kept.len() > self.max - 1 {
                let mut i = 0;
                self.kept.retain(|_| {
                    i += 1;
                    (i - 1) % 2 == 0
                });
                self.stride *= 2;
            }
        } else {
            self.last = Some(item);
        }
        self.seen += 1;
    }

    /// Items pushed so far.
    pub fn seen(&self) -> usize {
        self.seen
    }

    /// Stream items per kept item.
    pub fn stride(&self) -> usize {
        self.stride
    }

    pub fn finish(mut self) -> Vec<T> {
        if let Some(l) = self.last.take() {
            self.kept.push(l);
        }
        self.kept
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_streams_are_bounded_evenly_and_keep_both_ends() {
        let mut d = Decimator::new(5000);
        for i in 0..20_001usize {
            d.push(i);
        }
        assert_eq!(d.stride(), 8);
        let v = d.finish();
        assert!(v.len() <= 5000, "{}", v.len());
        assert_eq!(v[0], 0);
        assert_eq!(*v.last().unwrap(), 20_000);
        assert!(v.windows(2).take(v.len() - 2).all(|w| w[1] - w[0] == 8));
    }

    #[test]
    fn short_streams_are_kept_whole() {
        let mut d = Decimator::new(10);
        for i in 0..9 {
            d.push(i);
        }
        assert_eq!(d.finish(), (0..9).collect::<Vec<_>>());
    }
}
