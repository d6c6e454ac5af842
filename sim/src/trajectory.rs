//! The true trajectory of a scenario and its error-free strapdown quantities.
//!
//! Consumes a [`Scenario`]; emits [`TrueState`]s at any time, error-free
//! [`ImuIncrement`]s (or rate samples) at the scenario's IMU rate, and true path length.
//!
//! Attitude and velocity are analytic (from s(t), ψ(s), θ(s), φ(s)); position is the RK4
//! integral of the analytic NED velocity through the geodetic rates (Groves 2013 eq. 5.56)
//! on a fixed grid of half an IMU period, stored at checkpoints every second so that any
//! time can be reached quickly, and Hermite-interpolated between grid points.

use crate::plan::Plan;
use crate::scenario::Scenario;
use nalgebra::{Matrix3, Vector3};
use pignav_core::attitude::dcm_from_euler;
use pignav_core::earth;
use pignav_core::imu::ImuIncrement;

/// The true state at one time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrueState {
    pub t_s: f64,
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub h_m: f64,
    pub v_ned: Vector3<f64>,
    /// dv^n/dt (m/s²), the NED-frame derivative of `v_ned`.
    pub a_ned: Vector3<f64>,
    /// C_b^n.
    pub c_bn: Matrix3<f64>,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    /// Unwrapped (continuous) heading.
    pub heading_rad: f64,
    /// Body rate relative to the NED frame, resolved in body (rad/s).
    pub omega_nb_b: Vector3<f64>,
    /// What an ideal gyro measures (rad/s).
    pub omega_ib_b: Vector3<f64>,
    /// What an ideal accelerometer measures (m/s²).
    pub f_ib_b: Vector3<f64>,
    /// True path length along the centreline (m).
    pub s_m: f64,
    /// ds/dt (m/s).
    pub speed_mps: f64,
}

/// Position-free part of the state: pure functions of time.
#[derive(Debug, Clone, Copy)]
struct Kinematics {
    s_m: f64,
    speed_mps: f64,
    roll: f64,
    pitch: f64,
    heading: f64,
    v_ned: Vector3<f64>,
    a_ned: Vector3<f64>,
    omega_nb_b: Vector3<f64>,
}

/// Gauss–Legendre 5-point nodes and weights on [−1, 1] (exact to degree 9).
const GL5: [(f64, f64); 5] = [
    (-0.906_179_845_938_664, 0.236_926_885_056_189_1),
    (-0.538_469_310_105_683_1, 0.478_628_670_499_366_5),
    (0.0, 0.568_888_888_888_888_9),
    (0.538_469_310_105_683_1, 0.478_628_670_499_366_5),
    (0.906_179_845_938_664, 0.236_926_885_056_189_1),
];

/// Grid steps between stored position checkpoints.
const STEPS_PER_CHECKPOINT: usize = 800;

/// The true trajectory of a scenario.
#[derive(Debug, Clone)]
pub struct Trajectory {
    plan: Plan,
    lat0_rad: f64,
    lon0_rad: f64,
    h0_m: f64,
    imu_dt_s: f64,
    step_s: f64,
    /// (Δlat, Δlon, Δh) from the origin at grid index k·STEPS_PER_CHECKPOINT: offsets keep
    /// the rounding error of the sum at 1e-19 rad instead of 1e-16.
    checkpoints: Vec<Vector3<f64>>,
    breakpoints_t: Vec<f64>,
}

impl Trajectory {
    /// Builds the plan and integrates the position grid over the whole run (one pass).
    pub fn new(sc: &Scenario) -> Self {
        let plan = Plan::new(sc);
        let imu_dt_s = 1.0 / sc.rates.imu_hz;
        let mut traj = Self {
            breakpoints_t: plan.breakpoints_t(),
            plan,
            lat0_rad: sc.start.lat.to_radians(),
            lon0_rad: sc.start.lon.to_radians(),
            h0_m: sc.start.h,
            imu_dt_s,
            step_s: 0.5 * imu_dt_s,
            checkpoints: vec![Vector3::zeros()],
        };
        let n_steps = (traj.plan.t_end_s / traj.step_s).ceil() as usize + 2;
        let mut cur = Cursor::at_checkpoint(&traj, 0);
        let mut checkpoints = vec![Vector3::zeros()];
        for k in 1..=n_steps {
            cur.advance();
            if k % STEPS_PER_CHECKPOINT == 0 {
                checkpoints.push(cur.y0);
            }
        }
        traj.checkpoints = checkpoints;
        traj
    }

    pub fn plan(&self) -> &Plan {
        &self.plan
    }

    /// End of the run (s).
    pub fn duration_s(&self) -> f64 {
        self.plan.t_end_s
    }

    pub fn imu_dt_s(&self) -> f64 {
        self.imu_dt_s
    }

    /// Number of IMU intervals in the run.
    pub fn imu_intervals(&self) -> usize {
        (self.plan.t_end_s / self.imu_dt_s).round() as usize
    }

    /// The state at `t_s` (random access: integrates from the nearest checkpoint).
    pub fn state_at(&self, t_s: f64) -> TrueState {
        self.cursor().state_at(t_s)
    }

    /// A forward cursor: cheap sequential `state_at` calls.
    pub fn cursor(&self) -> Cursor<'_> {
        Cursor::at_checkpoint(self, 0)
    }

    /// Error-free angle and velocity increments over each IMU interval, in order.
    pub fn increments(&self) -> Increments<'_> {
        Increments {
            traj: self,
            cursor: self.cursor(),
            k: 1,
            n: self.imu_intervals(),
            bp_index: 0,
        }
    }

    /// Increments with the sensor errors of `model` (white noise, biases, scale factors).
    pub fn increments_with_errors(
        &self,
        mut model: crate::ImuErrorModel,
    ) -> impl Iterator<Item = ImuIncrement> + '_ {
        self.increments().map(move |inc| model.corrupt_increment(&inc))
    }

    /// Error-free ∫ω_ib^b dt and ∫f_ib^b dt over (a, b], split at the analytic breakpoints,
    /// Gauss–Legendre 5 points per piece.
    pub fn integrate(&self, a_s: f64, b_s: f64) -> (Vector3<f64>, Vector3<f64>) {
        let mut cur = self.cursor();
        let i = self.breakpoints_t.partition_point(|&t| t <= a_s);
        self.integrate_with(&mut cur, a_s, b_s, i).0
    }

    fn integrate_with(
        &self,
        cur: &mut Cursor<'_>,
        a_s: f64,
        b_s: f64,
        mut bp: usize,
    ) -> ((Vector3<f64>, Vector3<f64>), usize) {
        let mut dtheta = Vector3::zeros();
        let mut dv = Vector3::zeros();
        let mut lo = a_s;
        while bp < self.breakpoints_t.len() && self.breakpoints_t[bp] <= a_s {
            bp += 1;
        }
        loop {
            let hi = match self.breakpoints_t.get(bp) {
                Some(&t) if t < b_s => {
                    bp += 1;
                    t
                }
                _ => b_s,
            };
            let (mid, half) = (0.5 * (lo + hi), 0.5 * (hi - lo));
            for (x, w) in GL5 {
                let st = cur.state_at(mid + half * x);
                dtheta += st.omega_ib_b * (w * half);
                dv += st.f_ib_b * (w * half);
            }
            if hi >= b_s {
                return ((dtheta, dv), bp);
            }
            lo = hi;
        }
    }

    fn kinematics(&self, t_s: f64) -> Kinematics {
        let (s_m, sd, sdd) = self.plan.speed.eval(t_s);
        let g = self.plan.geom.eval(s_m);
        let (sp, cp) = g.pitch_rad.sin_cos();
        let (sy, cy) = g.heading_rad.sin_cos();
        let (sr, cr) = g.roll_rad.sin_cos();
        // Pipe axis and its partials: u = (cθ cψ, cθ sψ, −sθ).
        let u = Vector3::new(cp * cy, cp * sy, -sp);
        let du_dpsi = Vector3::new(-cp * sy, cp * cy, 0.0);
        let du_dtheta = Vector3::new(-sp * cy, -sp * sy, -cp);
        let (psi_dot, theta_dot, phi_dot) = (g.dheading * sd, g.dpitch * sd, g.droll * sd);
        // The bump moves the body up (−down) without tilting it.
        let bump_rate = g.dbump * sd;
        let bump_acc = g.ddbump * sd * sd + g.dbump * sdd;
        let v_ned = u * sd - Vector3::z() * bump_rate;
        let a_ned = u * sdd + (du_dpsi * psi_dot + du_dtheta * theta_dot) * sd - Vector3::z() * bump_acc;
        // Body rates from z-y-x Euler-angle rates (Groves 2013 ch. 2; checked numerically in tests).
        let omega_nb_b = Vector3::new(
            phi_dot - psi_dot * sp,
            theta_dot * cr + psi_dot * cp * sr,
            -theta_dot * sr + psi_dot * cp * cr,
        );
        Kinematics {
            s_m,
            speed_mps: sd,
            roll: g.roll_rad,
            pitch: g.pitch_rad,
            heading: g.heading_rad,
            v_ned,
            a_ned,
            omega_nb_b,
        }
    }

    /// d(Δlat, Δlon, Δh)/dt. Groves 2013 eq. 5.56.
    fn pos_rate(&self, y: &Vector3<f64>, v_ned: &Vector3<f64>) -> Vector3<f64> {
        earth::geodetic_rates(self.lat0_rad + y.x, self.h0_m + y.z, v_ned)
    }

    fn full_state(&self, t_s: f64, k: &Kinematics, y: &Vector3<f64>) -> TrueState {
        let lat = self.lat0_rad + y.x;
        let h = self.h0_m + y.z;
        let c_bn = dcm_from_euler(k.roll, k.pitch, k.heading);
        let c_nb = c_bn.transpose();
        let w_ie = earth::earth_rate_ned(lat);
        let w_en = earth::transport_rate_ned(lat, h, &k.v_ned);
        // ω_ib^b = ω_nb^b + C_n^b (ω_ie^n + ω_en^n); f^b = C_n^b (v̇ + (2ω_ie + ω_en) × v − g).
        // Groves 2013 eqs. 5.40, 5.54.
        let omega_ib_b = k.omega_nb_b + c_nb * (w_ie + w_en);
        let f_n = k.a_ned + (w_ie * 2.0 + w_en).cross(&k.v_ned) - earth::gravity_ned(lat, h);
        TrueState {
            t_s,
            lat_rad: lat,
            lon_rad: self.lon0_rad + y.y,
            h_m: h,
            v_ned: k.v_ned,
            a_ned: k.a_ned,
            c_bn,
            roll_rad: k.roll,
            pitch_rad: k.pitch,
            heading_rad: k.heading,
            omega_nb_b: k.omega_nb_b,
            omega_ib_b,
            f_ib_b: c_nb * f_n,
            s_m: k.s_m,
            speed_mps: k.speed_mps,
        }
    }
}

/// Forward-moving evaluator over the position grid: holds grid points k and k+1.
#[derive(Debug, Clone)]
pub struct Cursor<'a> {
    traj: &'a Trajectory,
    k: usize,
    y0: Vector3<f64>,
    y1: Vector3<f64>,
    r0: Vector3<f64>,
    r1: Vector3<f64>,
}

impl<'a> Cursor<'a> {
    fn at_checkpoint(traj: &'a Trajectory, c: usize) -> Self {
        let k = c * STEPS_PER_CHECKPOINT;
        let y0 = traj.checkpoints[c];
        let v0 = traj.kinematics(k as f64 * traj.step_s).v_ned;
        let r0 = traj.pos_rate(&y0, &v0);
        let mut cur = Self {
            traj,
            k,
            y0,
            y1: y0,
            r0,
            r1: r0,
        };
        cur.step_ahead();
        cur
    }

    fn t_of(&self, k: usize) -> f64 {
        k as f64 * self.traj.step_s
    }

    /// Computes grid point k+1 from k by RK4 on the geodetic rates.
    fn step_ahead(&mut self) {
        let tr = self.traj;
        let h = tr.step_s;
        let t = self.t_of(self.k);
        let v_mid = tr.kinematics(t + 0.5 * h).v_ned;
        let v_end = tr.kinematics(self.t_of(self.k + 1)).v_ned;
        let k1 = self.r0;
        let k2 = tr.pos_rate(&(self.y0 + k1 * (0.5 * h)), &v_mid);
        let k3 = tr.pos_rate(&(self.y0 + k2 * (0.5 * h)), &v_mid);
        let k4 = tr.pos_rate(&(self.y0 + k3 * h), &v_end);
        self.y1 = self.y0 + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        self.r1 = tr.pos_rate(&self.y1, &v_end);
    }

    fn advance(&mut self) {
        self.k += 1;
        self.y0 = self.y1;
        self.r0 = self.r1;
        self.step_ahead();
    }

    /// Position offset at `t_s`: cubic Hermite between the grid points around it.
    fn position(&mut self, t_s: f64) -> Vector3<f64> {
        let tr = self.traj;
        let t = t_s.max(0.0);
        let target = (t / tr.step_s).floor() as usize;
        let c = (target / STEPS_PER_CHECKPOINT).min(tr.checkpoints.len() - 1);
        if target < self.k || c * STEPS_PER_CHECKPOINT > self.k {
            *self = Cursor::at_checkpoint(tr, c);
        }
        while self.k < target {
            self.advance();
        }
        let h = tr.step_s;
        let x = (t - self.t_of(self.k)) / h;
        let (x2, x3) = (x * x, x * x * x);
        self.y0 * (2.0 * x3 - 3.0 * x2 + 1.0)
            + self.r0 * (h * (x3 - 2.0 * x2 + x))
            + self.y1 * (-2.0 * x3 + 3.0 * x2)
            + self.r1 * (h * (x3 - x2))
    }

    /// The true state at `t_s`; fastest when called with non-decreasing times.
    pub fn state_at(&mut self, t_s: f64) -> TrueState {
        let y = self.position(t_s);
        let k = self.traj.kinematics(t_s);
        self.traj.full_state(t_s, &k, &y)
    }
}

/// Iterator of error-free [`ImuIncrement`]s over (t_{k−1}, t_k], t_k = k·dt.
#[derive(Debug, Clone)]
pub struct Increments<'a> {
    traj: &'a Trajectory,
    cursor: Cursor<'a>,
    k: usize,
    n: usize,
    bp_index: usize,
}

impl Iterator for Increments<'_> {
    type Item = ImuIncrement;

    fn next(&mut self) -> Option<ImuIncrement> {
        if self.k > self.n {
            return None;
        }
        let dt = self.traj.imu_dt_s;
        let (a, b) = ((self.k - 1) as f64 * dt, self.k as f64 * dt);
        let ((dtheta_rad, dv_mps), bp) = self.traj.integrate_with(&mut self.cursor, a, b, self.bp_index);
        self.bp_index = bp;
        self.k += 1;
        Some(ImuIncrement {
            t_s: b,
            dt_s: b - a,
            dtheta_rad,
            dv_mps,
        })
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = (self.n + 1).saturating_sub(self.k);
        (left, Some(left))
    }
}
