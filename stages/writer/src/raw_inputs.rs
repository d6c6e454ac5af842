//! The raw sensor streams on their way into `run.mcap`, in an order fixed by the data.
//!
//! The writer receives the ingest's IMU, odometer and AGM messages merged with the result
//! rows by epoch, and how the merge interleaves them depends on how the ingest cut the
//! streams into messages (`[engine] imu_batch_samples`). [`RawInputOrder`] holds the raw
//! samples and releases those of the epochs before a row message's epoch, sorted by time
//! (IMU before odometer before AGM at equal times), just before that message's rows are
//! written. When a row message of epoch k arrives every raw message of an earlier epoch has
//! arrived (the merge hands messages over in epoch order), so the recording is the same
//! bytes however the streams were cut.

use pignav_core::imu::ImuIncrement;
use pignav_core::runfolder::{AgmRecord, OdometerRecord};

/// One sample of a raw sensor stream.
#[derive(Debug, Clone, PartialEq)]
pub enum RawInput {
    Imu(ImuIncrement),
    Odometer(OdometerRecord),
    Agm(AgmRecord),
}

impl RawInput {
    /// Acquisition time (s).
    pub fn t_s(&self) -> f64 {
        match self {
            RawInput::Imu(i) => i.t_s,
            RawInput::Odometer(o) => o.t,
            RawInput::Agm(a) => a.t,
        }
    }

    /// Order among samples of the same time.
    fn stream_rank(&self) -> u8 {
        match self {
            RawInput::Imu(_) => 0,
            RawInput::Odometer(_) => 1,
            RawInput::Agm(_) => 2,
        }
    }
}

/// Raw samples waiting for the rows of a later epoch.
#[derive(Debug, Default)]
pub struct RawInputOrder {
    /// `(epoch, sample)` in arrival order.
    held: Vec<(u64, RawInput)>,
}

impl RawInputOrder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Holds the samples of one message of `epoch`.
    pub fn push(&mut self, epoch: u64, samples: impl IntoIterator<Item = RawInput>) {
        self.held.extend(samples.into_iter().map(|s| (epoch, s)));
    }

    /// Samples held.
    pub fn len(&self) -> usize {
        self.held.len()
    }

    pub fn is_empty(&self) -> bool {
        self.held.is_empty()
    }

    /// The samples of epochs before `epoch`, by (time, stream); the rest stay held.
    pub fn release_before(&mut self, epoch: u64) -> Vec<RawInput> {
        let (mut due, keep): (Vec<_>, Vec<_>) = self.held.drain(..).partition(|(e, _)| *e < epoch);
        self.held = keep;
        // Stable: samples of one stream and time keep their file order.
        due.sort_by(|(_, a), (_, b)| {
            a.t_s()
                .total_cmp(&b.t_s())
                .then(a.stream_rank().cmp(&b.stream_rank()))
        });
        due.into_iter().map(|(_, s)| s).collect()
    }

    /// Everything held, by (time, stream): the end of the run.
    pub fn release_all(&mut self) -> Vec<RawInput> {
        self.release_before(u64::MAX)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pignav_core::runfolder::MAX_WHEELS;

    fn imu(t_s: f64) -> RawInput {
        RawInput::Imu(ImuIncrement {
            t_s,
            dt_s: 0.1,
            ..Default::default()
        })
    }
    fn odo(t: f64) -> RawInput {
        RawInput::Odometer(OdometerRecord {
            t,
            wheels: 1,
            d: [t; MAX_WHEELS],
        })
    }
    fn times(v: &[RawInput]) -> Vec<(f64, u8)> {
        v.iter().map(|s| (s.t_s(), s.stream_rank())).collect()
    }

    /// The same samples of epochs 0 and 1 in two cuts: whole epochs with the odometer
    /// first, and 1-sample IMU messages interleaved with the odometer.
    #[test]
    fn release_order_does_not_depend_on_how_the_streams_were_cut() {
        let mut whole = RawInputOrder::new();
        whole.push(0, [odo(0.05), odo(0.1)]);
        whole.push(0, [imu(0.05), imu(0.1)]);
        whole.push(1, [imu(0.15), imu(0.2)]);
        let mut cut = RawInputOrder::new();
        cut.push(0, [imu(0.05)]);
        cut.push(0, [odo(0.05)]);
        cut.push(0, [imu(0.1)]);
        cut.push(1, [imu(0.15)]);
        cut.push(0, [odo(0.1)]);
        cut.push(1, [imu(0.2)]);
        let a = whole.release_before(1);
        let b = cut.release_before(1);
        assert_eq!(a, b);
        assert_eq!(times(&a), vec![(0.05, 0), (0.05, 1), (0.1, 0), (0.1, 1)]);
        assert_eq!((whole.len(), cut.len()), (2, 2), "epoch 1 stays held");
        assert_eq!(whole.release_all(), cut.release_all());
        assert!(whole.is_empty() && cut.is_empty());
    }

    #[test]
    fn samples_of_one_stream_and_time_keep_their_order() {
        let mut q = RawInputOrder::new();
        let first = RawInput::Agm(AgmRecord {
            t: 1.0,
            id: "A".into(),
            lat: 45.0,
            lon: -75.0,
            h: 80.0,
        });
        let mut second = first.clone();
        if let RawInput::Agm(a) = &mut second {
            a.id = "B".into();
        }
        q.push(3, [first.clone(), imu(1.0)]);
        q.push(3, [second.clone()]);
        assert!(q.release_before(3).is_empty(), "epoch 3 is not before epoch 3");
        assert_eq!(q.release_before(4), vec![imu(1.0), first, second]);
    }
}
