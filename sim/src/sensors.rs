//! Sensor error models, matching the specs written to `run.toml` (FORMATS.md):
//! IMU white noise from ARW/VRW, a turn-on bias, a first-order Gauss–Markov bias with
//! σ = bias instability and τ from the spec, a scale-factor error; odometer wheels with a
//! per-wheel scale error, slip during surges, pulse quantisation and white noise.
//!
//! Each model draws from its own ChaCha stream of the run's noise seed, so adding a
//! sensor never changes another's noise.

use crate::scenario::{ImuModelSpec, OdometerModelSpec};
use crate::shape::smoothstep;
use nalgebra::Vector3;
use pignav_core::imu::ImuIncrement;
use pignav_core::runfolder::{ImuSpec, MAX_WHEELS};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// ChaCha stream numbers per consumer of the noise seed.
pub(crate) mod stream {
    pub const IMU: u64 = 1;
    pub const ODOMETER: u64 = 2;
    pub const AGM: u64 = 3;
    pub const HEADING: u64 = 4;
}

/// A ChaCha8 generator for one consumer of the noise seed.
pub fn noise_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

pub(crate) fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

fn gauss3(rng: &mut ChaCha8Rng, sigma: f64) -> Vector3<f64> {
    Vector3::new(gauss(rng), gauss(rng), gauss(rng)) * sigma
}

/// The run.toml [imu] block of a scenario's IMU model.
pub fn imu_spec(m: &ImuModelSpec) -> ImuSpec {
    ImuSpec {
        gyro_arw: m.gyro_arw,
        gyro_bias_instability: m.gyro_bias_instability,
        gyro_bias_tau: m.gyro_bias_tau,
        accel_vrw: m.accel_vrw,
        accel_bias_instability: m.accel_bias_instability,
        accel_bias_tau: m.accel_bias_tau,
    }
}

/// One triad (gyro or accelerometer): white noise density, Gauss–Markov bias, turn-on
/// bias, scale factor.
#[derive(Debug, Clone)]
struct Triad {
    /// White-noise density (unit/s/√Hz · s = unit·√s).
    noise_density: f64,
    gm_sigma: f64,
    gm_tau_s: f64,
    gm: Vector3<f64>,
    turn_on: Vector3<f64>,
    scale: Vector3<f64>,
}

impl Triad {
    fn new(rng: &mut ChaCha8Rng, noise: f64, gm_sigma: f64, tau: f64, turn_on: f64, scale: f64) -> Self {
        Self {
            noise_density: noise,
            gm_sigma,
            gm_tau_s: tau,
            // Started from its stationary distribution: the turn-on part of a GM bias.
            gm: gauss3(rng, gm_sigma),
            turn_on: gauss3(rng, turn_on),
            scale: gauss3(rng, scale),
        }
    }

    /// Corrupts an increment ∫x dt over `dt_s`, then steps the bias.
    fn increment(&mut self, rng: &mut ChaCha8Rng, x: &Vector3<f64>, dt_s: f64) -> Vector3<f64> {
        // White rate noise of density N integrates to σ = N·√dt per increment.
        let out = x
            + x.component_mul(&self.scale)
            + (self.gm + self.turn_on) * dt_s
            + gauss3(rng, self.noise_density * dt_s.sqrt());
        self.step_bias(rng, dt_s);
        out
    }

    /// Corrupts a rate sample of a sensor sampled every `dt_s`, then steps the bias.
    fn sample(&mut self, rng: &mut ChaCha8Rng, x: &Vector3<f64>, dt_s: f64) -> Vector3<f64> {
        let out = x
            + x.component_mul(&self.scale)
            + self.gm
            + self.turn_on
            + gauss3(rng, self.noise_density / dt_s.sqrt());
        self.step_bias(rng, dt_s);
        out
    }

    /// Exact discretisation of the first-order Gauss–Markov process ḃ = −b/τ + w, stationary σ.
    fn step_bias(&mut self, rng: &mut ChaCha8Rng, dt_s: f64) {
        let phi = (-dt_s / self.gm_tau_s).exp();
        self.gm = self.gm * phi + gauss3(rng, self.gm_sigma * (1.0 - phi * phi).sqrt());
    }
}

/// IMU errors of the scenario, applied to error-free increments or rate samples.
#[derive(Debug, Clone)]
pub struct ImuErrorModel {
    rng: ChaCha8Rng,
    gyro: Triad,
    accel: Triad,
}

impl ImuErrorModel {
    pub fn new(m: &ImuModelSpec, seed: u64) -> Self {
        let spec = imu_spec(m);
        let mut rng = noise_rng(seed, stream::IMU);
        let g_to = m.gyro_turn_on.to_radians() / 3600.0;
        let a_to = m.accel_turn_on * 1e-6 * 9.806_65;
        let gyro = Triad::new(
            &mut rng,
            spec.gyro_arw_rad_per_sqrt_s(),
            spec.gyro_bias_rad_s(),
            m.gyro_bias_tau,
            g_to,
            m.gyro_scale_ppm * 1e-6,
        );
        let accel = Triad::new(
            &mut rng,
            spec.accel_vrw_m_per_s_sqrt_s(),
            spec.accel_bias_m_s2(),
            m.accel_bias_tau,
            a_to,
            m.accel_scale_ppm * 1e-6,
        );
        Self { rng, gyro, accel }
    }

    /// Current total gyro bias (rad/s) and accelerometer bias (m/s²).
    pub fn biases(&self) -> (Vector3<f64>, Vector3<f64>) {
        (
            self.gyro.gm + self.gyro.turn_on,
            self.accel.gm + self.accel.turn_on,
        )
    }

    pub fn corrupt_increment(&mut self, inc: &ImuIncrement) -> ImuIncrement {
        ImuIncrement {
            dtheta_rad: self.gyro.increment(&mut self.rng, &inc.dtheta_rad, inc.dt_s),
            dv_mps: self.accel.increment(&mut self.rng, &inc.dv_mps, inc.dt_s),
            ..*inc
        }
    }

    /// Corrupts instantaneous rates (ω, f) of a sensor sampled every `dt_s`.
    pub fn corrupt_rates(
        &mut self,
        omega: &Vector3<f64>,
        f: &Vector3<f64>,
        dt_s: f64,
    ) -> (Vector3<f64>, Vector3<f64>) {
        (
            self.gyro.sample(&mut self.rng, omega, dt_s),
            self.accel.sample(&mut self.rng, f, dt_s),
        )
    }
}

/// Odometer wheels: the deterministic reading (true wheel path, scale, slip, pulses)
/// at any time, and per-sample white noise for the sample stream.
#[derive(Debug, Clone)]
pub struct OdometerModel {
    wheels: usize,
    offsets_m: Vec<f64>,
    scale: Vec<f64>,
    /// (t0, dur, slip per wheel): slip grows by a smoothstep over each surge.
    slips: Vec<(f64, f64, Vec<f64>)>,
    pulse_m: f64,
    noise_std_m: f64,
    errors: bool,
    rng: ChaCha8Rng,
}

impl OdometerModel {
    /// `surges`: (t0, duration) of the surge phases of the plan.
    pub fn new(m: &OdometerModelSpec, surges: &[(f64, f64)], seed: u64, errors: bool) -> Self {
        let mut rng = noise_rng(seed, stream::ODOMETER);
        let wheels = m.wheels.min(MAX_WHEELS);
        let scale = (0..wheels).map(|_| m.scale_std * gauss(&mut rng)).collect();
        let slips = surges
            .iter()
            .map(|&(t0, dur)| {
                (
                    t0,
                    dur,
                    (0..wheels).map(|_| m.slip_std_m * gauss(&mut rng)).collect(),
                )
            })
            .collect();
        Self {
            wheels,
            offsets_m: m.lateral_offset_m.clone(),
            scale,
            slips,
            pulse_m: m.pulse_m,
            noise_std_m: m.noise_std,
            errors,
            rng,
        }
    }

    pub fn wheels(&self) -> usize {
        self.wheels
    }

    /// Relative scale error of each wheel.
    pub fn scale_errors(&self) -> &[f64] {
        &self.scale
    }

    /// True distance travelled by wheel `i`: a wheel `o` right of the axis runs
    /// s − o·(ψ − ψ0) (exact for level, roll-free motion; the corridor robot).
    pub fn true_wheel_m(&self, i: usize, s_m: f64, heading_change_rad: f64) -> f64 {
        s_m - self.offsets_m[i] * heading_change_rad
    }

    /// Reading of wheel `i` at `t_s` without the per-sample white noise.
    pub fn reading_m(&self, i: usize, t_s: f64, s_m: f64, heading_change_rad: f64) -> f64 {
        let d = self.true_wheel_m(i, s_m, heading_change_rad);
        if !self.errors {
            return d;
        }
        let slip: f64 = self
            .slips
            .iter()
            .filter(|(t0, _, _)| *t0 <= t_s)
            .map(|(t0, dur, w)| w[i] * smoothstep((t_s - t0) / dur).0)
            .sum();
        let read = (1.0 + self.scale[i]) * (d + slip);
        if self.pulse_m > 0.0 {
            (read / self.pulse_m).floor() * self.pulse_m
        } else {
            read
        }
    }

    /// One sample of all wheels (with white noise when errors are on).
    pub fn sample(&mut self, t_s: f64, s_m: f64, heading_change_rad: f64) -> [f64; MAX_WHEELS] {
        let mut d = [0.0; MAX_WHEELS];
        for (i, x) in d.iter_mut().enumerate().take(self.wheels) {
            *x = self.reading_m(i, t_s, s_m, heading_change_rad);
            if self.errors {
                *x += self.noise_std_m * gauss(&mut self.rng);
            }
        }
        d
    }
}

/// Iterator of odometer samples at `hz` over a whole trajectory, t = k/hz.
#[derive(Debug)]
pub struct OdometerSamples<'a> {
    cursor: crate::Cursor<'a>,
    model: OdometerModel,
    heading0_rad: f64,
    hz: f64,
    k: u64,
    n: u64,
}

impl<'a> OdometerSamples<'a> {
    /// `heading0_rad`: the launch heading, from which wheel offsets count the turning.
    pub fn new(traj: &'a crate::Trajectory, model: OdometerModel, hz: f64, heading0_rad: f64) -> Self {
        Self {
            cursor: traj.cursor(),
            model,
            heading0_rad,
            hz,
            k: 0,
            n: (traj.duration_s() * hz + 1e-9).floor() as u64,
        }
    }

    /// The model (for readings at arbitrary times, e.g. the log distance of a finding).
    pub fn model(&self) -> &OdometerModel {
        &self.model
    }
}

impl Iterator for OdometerSamples<'_> {
    type Item = pignav_core::runfolder::OdometerRecord;

    fn next(&mut self) -> Option<Self::Item> {
        if self.k > self.n {
            return None;
        }
        let t = self.k as f64 / self.hz;
        self.k += 1;
        let st = self.cursor.state_at(t);
        Some(pignav_core::runfolder::OdometerRecord {
            t,
            wheels: self.model.wheels(),
            d: self.model.sample(t, st.s_m, st.heading_rad - self.heading0_rad),
        })
    }
}
