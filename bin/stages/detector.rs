//! Detector adapter: raw IMU (roll-immune along-axis accelerometer and the turn rate),
//! the odometer distance and the mechanization's attitude into the junction detector.
//! After every IMU batch it publishes the junctions it finalised and one progress
//! message (watermark, open junction), both keyed by the batch's epoch and the
//! watermark, so the filter knows which samples are classified.

use super::StageContext;
use anyhow::Result;
use pignav_core::attitude::pitch_heading_from_dcm;
use pignav_detector::{DetectorConfig, JunctionDetector, JunctionEvent, JunctionKind, WheelTravel};
use pignav_topology::messages::{Header, JunctionWire};
use pignav_topology::{Message, Outputs, StageLogic};

const NAV: usize = 0;
const IMU: usize = 1;
const ODOMETER: usize = 2;
const JUNCTIONS: usize = 0;

/// `junction_kind` codes on the wire.
pub mod code {
    /// Progress only: `t_end_s` = watermark (NaN: none yet), `t_start_s` = start of the
    /// junction still open (NaN: none).
    pub const PROGRESS: u32 = 0;
    pub const BEND: u32 = 1;
    pub const WELD: u32 = 2;
    pub const FITTING: u32 = 3;
}

pub struct DetectorStage {
    config: DetectorConfig,
    detector: Option<JunctionDetector>,
    /// The one distance the detector runs on, from the wheels.
    wheels: WheelTravel,
    last_header: Header,
}

impl DetectorStage {
    pub fn new(ctx: &StageContext) -> Result<Self> {
        let mut config = ctx.config.detector.clone();
        if let Some(l) = ctx.run.config.pipe.as_ref().and_then(|p| p.joint_length_m) {
            config.joint_length_m = l;
        }
        Ok(Self {
            config,
            detector: None,
            wheels: WheelTravel::default(),
            last_header: Header::default(),
        })
    }

    fn publish(&mut self, header: Header, out: &mut Outputs<'_>) -> Result<()> {
        let Some(det) = &mut self.detector else {
            return Ok(());
        };
        let watermark = det.classified_up_to_s();
        // Keyed like the IMU batch just handled (the mechanization keys its nav batch the
        // same way): the filter's merge then finds this progress waiting when the nav batch
        // of the same epoch arrives, instead of waiting one epoch for the next one.
        let key = header;
        for e in det.drain_events() {
            out.send(JUNCTIONS, event_wire(key, &e))?;
        }
        let progress = JunctionWire {
            header: key,
            t_start_s: det.open_junction_start_s().unwrap_or(f64::NAN),
            t_end_s: watermark.unwrap_or(f64::NAN),
            junction_kind: code::PROGRESS,
            ..JunctionWire::default()
        };
        out.send(JUNCTIONS, progress)
    }
}

fn event_wire(header: Header, e: &JunctionEvent) -> JunctionWire {
    JunctionWire {
        header,
        t_start_s: e.t_start_s,
        t_end_s: e.t_end_s,
        distance_start_m: e.distance_start_m,
        distance_end_m: e.distance_end_m,
        heading_change_rad: e.heading_change_rad,
        pitch_change_rad: e.pitch_change_rad,
        junction_kind: match e.kind {
            JunctionKind::Bend => code::BEND,
            JunctionKind::Weld => code::WELD,
            JunctionKind::Fitting => code::FITTING,
        },
        _pad: 0,
    }
}

impl StageLogic for DetectorStage {
    fn on_message(&mut self, input: usize, msg: &Message, out: &mut Outputs<'_>) -> Result<()> {
        match (input, msg) {
            (IMU, Message::Imu(batch)) => {
                for inc in batch.increments() {
                    if self.detector.is_none() {
                        let rate_hz = (1.0 / inc.dt_s * 1e3).round() / 1e3;
                        self.detector = Some(JunctionDetector::new(self.config.clone(), rate_hz)?);
                    }
                    if let Some(det) = &mut self.detector {
                        det.push_imu(&inc)?;
                    }
                }
                self.last_header = batch.header;
                self.publish(batch.header, out)
            }
            (ODOMETER, Message::Odometer(batch)) => {
                if let Some(det) = &mut self.detector {
                    for r in batch.records() {
                        det.push_odometer(r.t, self.wheels.distance_m(r.distances()))?;
                    }
                }
                Ok(())
            }
            (NAV, Message::NavState(batch)) => {
                if let Some(det) = &mut self.detector {
                    for s in batch.states() {
                        // The detector needs the track direction only: no roll atan2.
                        let c_bn = nalgebra::Matrix3::from_row_slice(&s.c_bn);
                        let (pitch, heading) = pitch_heading_from_dcm(&c_bn);
                        det.push_attitude(s.t_s, heading, pitch)?;
                    }
                }
                Ok(())
            }
            (i, m) => anyhow::bail!("detector: unexpected {:?} on input {i}", m.msg_type()),
        }
    }

    fn counters(&self) -> Vec<(String, u64)> {
        vec![("odometer_wheels_stalled".into(), self.wheels.stalls())]
    }

    /// The end of data classifies the tail: publish what it finalised.
    fn on_end(&mut self, out: &mut Outputs<'_>) -> Result<()> {
        if let Some(det) = &mut self.detector {
            det.finish();
        }
        self.publish(self.last_header, out)
    }
}
