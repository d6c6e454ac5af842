//! Per-epoch records: what the RTS smoother needs and what the trajectory output shows.

use crate::state::{matrix_from_slice, vector_from_slice, Matrix, Vector, N, POS};
use nalgebra::{Matrix3, Vector3};
use pignav_core::attitude::{euler_from_dcm, wrap_deg_360};
use pignav_core::runfolder::TrajectoryRow;
use pignav_mechanization::NavState;
use serde::{Deserialize, Serialize};

/// A [`NavState`] as plain numbers (serde, spill files).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NavSnapshot {
    pub t_s: f64,
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub h_m: f64,
    pub v_ned_mps: [f64; 3],
    /// C_b^n, column-major.
    pub c_bn: [f64; 9],
}

impl From<&NavState> for NavSnapshot {
    fn from(n: &NavState) -> Self {
        let mut c = [0.0; 9];
        c.copy_from_slice(n.c_bn.as_slice());
        Self {
            t_s: n.t_s,
            lat_rad: n.lat_rad,
            lon_rad: n.lon_rad,
            h_m: n.h_m,
            v_ned_mps: [n.v_ned_mps.x, n.v_ned_mps.y, n.v_ned_mps.z],
            c_bn: c,
        }
    }
}

impl NavSnapshot {
    pub fn to_nav(&self) -> NavState {
        NavState {
            t_s: self.t_s,
            lat_rad: self.lat_rad,
            lon_rad: self.lon_rad,
            h_m: self.h_m,
            v_ned_mps: Vector3::from(self.v_ned_mps),
            c_bn: Matrix3::from_column_slice(&self.c_bn),
        }
    }
}

/// A turn an IMU gap hid, found at a later reference (`Ekf::update_position`): the
/// epochs after the gap's end and before that reference carry the coast's heading, their
/// path turned by −`turn_rad` about the gap's end. The smoother turns their rows back.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HiddenTurn {
    /// The end of the gap (s).
    pub t_gap_s: f64,
    /// The turn about the vertical (rad, positive clockwise seen from above: heading up).
    pub turn_rad: f64,
    /// Where the gap ended (the pivot).
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub h_m: f64,
}

impl HiddenTurn {
    /// Turns `row` (an epoch between the gap and the reference) about the pivot:
    /// position, horizontal velocity and heading.
    pub fn apply(&self, row: &mut TrajectoryRow) {
        let lat = row.lat.to_radians();
        let rm = pignav_core::earth::meridian_radius_m(lat) + row.h;
        let rn = (pignav_core::earth::transverse_radius_m(lat) + row.h) * lat.cos();
        let (n, e) = (
            (lat - self.lat_rad) * rm,
            (row.lon.to_radians() - self.lon_rad) * rn,
        );
        let (s, c) = self.turn_rad.sin_cos();
        let turn = |x: f64, y: f64| (c * x - s * y, s * x + c * y);
        let (n2, e2) = turn(n, e);
        row.lat = (self.lat_rad + n2 / rm).to_degrees();
        row.lon = (self.lon_rad + e2 / rn).to_degrees();
        (row.vn, row.ve) = turn(row.vn, row.ve);
        row.heading = wrap_deg_360(row.heading + self.turn_rad.to_degrees());
    }
}

/// One output epoch k. `correction` is x̂_{k|k}, the error estimate fed back at k (the
/// forward error relative to `nav` is zero); `nav` is the corrected nominal state;
/// `phi` is Φ from epoch k−1 to k (including a segment-start clone), `p_pred` P_{k|k−1}.
#[derive(Debug, Clone, PartialEq)]
pub struct EpochRecord {
    pub t_s: f64,
    pub distance_m: f64,
    pub nav: NavSnapshot,
    pub correction: Vector,
    pub p_post: Matrix,
    pub p_pred: Matrix,
    pub phi: Matrix,
    /// The turn a reference at this epoch found hidden in an earlier IMU gap.
    pub hidden_turn: Option<HiddenTurn>,
    /// The factor a reference at this epoch scaled the covariance of every epoch before it
    /// by (the filter found itself too sure of the run; 1 when not): P_{k|k−1} and P_{k|k}
    /// include it, the smoother scales the records before it alike.
    pub history_scale: f64,
}

/// Entries of a packed symmetric N×N matrix (upper triangle, column by column).
const PACKED: usize = N * (N + 1) / 2;

/// Number of f64 in the binary form of a record (covariances packed symmetric).
pub const RECORD_F64S: usize = 2 + 16 + N + 2 * PACKED + N * N + HIDDEN_TURN_F64S + 1;

/// Words of [`HiddenTurn`] at the end of a record: 1 and its five numbers, or six zeros
/// (no NaN: snapshots carry records through JSON, which has none).
const HIDDEN_TURN_F64S: usize = 6;

/// Writes little-endian f64 words into a byte slice, in order.
struct WordWriter<'a> {
    out: std::slice::ChunksExactMut<'a, u8>,
}

impl WordWriter<'_> {
    fn put(&mut self, w: f64) {
        if let Some(c) = self.out.next() {
            c.copy_from_slice(&w.to_le_bytes());
        }
    }
    fn put_all(&mut self, ws: &[f64]) {
        for &w in ws {
            self.put(w);
        }
    }
    /// Upper triangle, column by column.
    fn put_packed(&mut self, m: &Matrix) {
        let ms = m.as_slice();
        for j in 0..N {
            self.put_all(&ms[j * N..j * N + j + 1]);
        }
    }
}

fn unpack(w: &[f64]) -> Matrix {
    let mut m = Matrix::zeros();
    let mut at = 0;
    for j in 0..N {
        for i in 0..=j {
            m[(i, j)] = w[at];
            m[(j, i)] = w[at];
            at += 1;
        }
    }
    m
}

impl EpochRecord {
    /// Appends the little-endian f64 words, fixed length [`RECORD_F64S`] (spill files,
    /// wire payloads): head, C_b^n, x̂, P_{k|k} and P_{k|k−1} packed, Φ column-major.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let at = out.len();
        out.resize(at + RECORD_F64S * 8, 0);
        let n = &self.nav;
        let mut w = WordWriter {
            out: out[at..].chunks_exact_mut(8),
        };
        w.put_all(&[self.t_s, self.distance_m, n.t_s, n.lat_rad, n.lon_rad, n.h_m]);
        w.put_all(&n.v_ned_mps);
        w.put_all(&n.c_bn);
        w.put_all(self.correction.as_slice());
        w.put_packed(&self.p_post);
        w.put_packed(&self.p_pred);
        w.put_all(self.phi.as_slice());
        let t = self.hidden_turn;
        w.put_all(&t.map_or([0.0; HIDDEN_TURN_F64S], |t| {
            [1.0, t.t_gap_s, t.turn_rad, t.lat_rad, t.lon_rad, t.h_m]
        }));
        w.put(self.history_scale);
    }

    /// Inverse of [`EpochRecord::encode`]; `None` on a wrong length.
    pub fn decode(bytes: &[u8]) -> Option<Self> {
        if bytes.len() != RECORD_F64S * 8 {
            return None;
        }
        let w: Vec<f64> = bytes
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
            .collect();
        let mut c = [0.0; 9];
        c.copy_from_slice(&w[9..18]);
        let mut at = 18;
        let mut take = |n: usize| {
            let s = &w[at..at + n];
            at += n;
            s
        };
        let correction = vector_from_slice(take(N))?;
        let p_post = unpack(take(PACKED));
        let p_pred = unpack(take(PACKED));
        let phi = matrix_from_slice(take(N * N))?;
        let t = take(HIDDEN_TURN_F64S);
        let hidden_turn = (t[0] == 1.0).then(|| HiddenTurn {
            t_gap_s: t[1],
            turn_rad: t[2],
            lat_rad: t[3],
            lon_rad: t[4],
            h_m: t[5],
        });
        let history_scale = take(1)[0];
        Some(Self {
            t_s: w[0],
            distance_m: w[1],
            nav: NavSnapshot {
                t_s: w[2],
                lat_rad: w[3],
                lon_rad: w[4],
                h_m: w[5],
                v_ned_mps: [w[6], w[7], w[8]],
                c_bn: c,
            },
            correction,
            p_post,
            p_pred,
            phi,
            hidden_turn,
            history_scale,
        })
    }

    /// [`EpochRecord::trajectory_row`] of an encoded record, reading only the words it
    /// needs (the forward row of a stage that passes the bytes on); `None` on a wrong length.
    pub fn encoded_trajectory_row(bytes: &[u8]) -> Option<TrajectoryRow> {
        if bytes.len() != RECORD_F64S * 8 {
            return None;
        }
        let word = |at: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&bytes[at * 8..at * 8 + 8]);
            f64::from_le_bytes(b)
        };
        let mut c_bn = [0.0; 9];
        for (i, c) in c_bn.iter_mut().enumerate() {
            *c = word(9 + i);
        }
        let nav = NavSnapshot {
            t_s: word(2),
            lat_rad: word(3),
            lon_rad: word(4),
            h_m: word(5),
            v_ned_mps: [word(6), word(7), word(8)],
            c_bn,
        };
        // P_{k|k} packed after the head (18 words) and x̂; (j, j) is word j(j+1)/2 + j of it.
        let diag = |j: usize| word(18 + N + j * (j + 1) / 2 + j);
        let var = [diag(POS), diag(POS + 1), diag(POS + 2)];
        Some(trajectory_row_from_variances(&nav, word(1), &var))
    }

    /// The time of an encoded record (its first word); `None` on a wrong length.
    pub fn encoded_t_s(bytes: &[u8]) -> Option<f64> {
        if bytes.len() != RECORD_F64S * 8 {
            return None;
        }
        let mut b = [0u8; 8];
        b.copy_from_slice(&bytes[..8]);
        Some(f64::from_le_bytes(b))
    }

    /// The trajectory row of this epoch with σ from `p_post`.
    pub fn trajectory_row(&self) -> TrajectoryRow {
        trajectory_row(&self.nav, self.distance_m, &self.p_post)
    }
}

/// A trajectory row of `nav` with 1σ position from `p` (degrees in the output, FORMATS.md).
pub fn trajectory_row(nav: &NavSnapshot, distance_m: f64, p: &Matrix) -> TrajectoryRow {
    let var = [p[(POS, POS)], p[(POS + 1, POS + 1)], p[(POS + 2, POS + 2)]];
    trajectory_row_from_variances(nav, distance_m, &var)
}

/// [`trajectory_row`] from the N, E, D position variances (m²).
fn trajectory_row_from_variances(nav: &NavSnapshot, distance_m: f64, var: &[f64; 3]) -> TrajectoryRow {
    let (roll, pitch, heading) = euler_from_dcm(&Matrix3::from_column_slice(&nav.c_bn));
    TrajectoryRow {
        t: nav.t_s,
        distance: distance_m,
        lat: nav.lat_rad.to_degrees(),
        lon: nav.lon_rad.to_degrees(),
        h: nav.h_m,
        vn: nav.v_ned_mps[0],
        ve: nav.v_ned_mps[1],
        vd: nav.v_ned_mps[2],
        roll: roll.to_degrees(),
        pitch: pitch.to_degrees(),
        heading: wrap_deg_360(heading.to_degrees()),
        std_n: var[0].max(0.0).sqrt(),
        std_e: var[1].max(0.0).sqrt(),
        std_d: var[2].max(0.0).sqrt(),
    }
}

/// Removes an error estimate (NavCorrection's convention, est − true) from a nominal
/// state: the nav part of `x` (δr NED m, δv, ψ). Used by the smoother; matches what the
/// mechanization's `apply_correction` does with the same numbers.
pub fn remove_error(nav: &NavSnapshot, x: &Vector) -> NavSnapshot {
    let v3 = |at: usize| Vector3::new(x[at], x[at + 1], x[at + 2]);
    let c = pignav_mechanization::NavCorrection {
        position_error_ned_m: v3(0),
        velocity_error_ned_mps: v3(3),
        attitude_error_rad: v3(6),
        ..Default::default()
    };
    NavSnapshot::from(&nav.to_nav().corrected(&c))
}
