//! Run folders from a generator that knows nothing of pignav but FORMATS.md: its own
//! WGS84 radii, normal gravity, Earth and transport rate, FRD body on an NED frame, and
//! the file conventions as written there (increments "over the interval that ends at
//! `t`", rates "sampled at `t`"). Our simulator and our engine share code and could share
//! a misreading of the contract; this generator shares none. Its sensors are exact, so
//! what is left in the solution is the engine's own numerical error.

mod common;

use common::*;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

const LIMIT: Duration = Duration::from_secs(30);

/// WGS84.
const A_M: f64 = 6_378_137.0;
const E2: f64 = 0.006_694_379_990_14;
const EARTH_RATE_RAD_S: f64 = 7.292_115e-5;
/// The generator's own time step (s).
const DT_S: f64 = 0.001;

/// Meridian and transverse radii of curvature (m).
fn radii(lat: f64) -> (f64, f64) {
    let d = 1.0 - E2 * lat.sin().powi(2);
    (A_M * (1.0 - E2) / d.powf(1.5), A_M / d.sqrt())
}

/// Somigliana normal gravity with the free-air gradient (m/s²).
fn gravity(lat: f64, h: f64) -> f64 {
    let s2 = lat.sin().powi(2);
    9.780_325_335_9 * (1.0 + 0.001_931_852_652_41 * s2) / (1.0 - E2 * s2).sqrt() - 3.086e-6 * h
}

type V3 = [f64; 3];
type M3 = [[f64; 3]; 3];

fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Body-to-NED rotation from roll, pitch, heading (z-y-x).
fn c_nb(r: f64, p: f64, y: f64) -> M3 {
    let (sr, cr, sp, cp, sy, cy) = (r.sin(), r.cos(), p.sin(), p.cos(), y.sin(), y.cos());
    [
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ]
}

/// Mᵀv.
fn tr_mul(m: &M3, v: V3) -> V3 {
    std::array::from_fn(|j| (0..3).map(|i| m[i][j] * v[i]).sum())
}

/// A pipe piece: length (m), heading and pitch curvature (rad/m) of its constant part;
/// the curvature ramps linearly over the first and last third (at most 2 m) of a bend.
struct Piece(f64, f64, f64);

/// Pipe direction and its rate per metre at arc length `s` (m).
fn pipe_at(pieces: &[Piece], heading0: f64, s: f64) -> (f64, f64, f64, f64) {
    let (mut psi, mut th, mut start) = (heading0, 0.0, 0.0);
    for Piece(l, kh, kv) in pieces {
        let e = (l / 3.0).min(2.0);
        let x = (s - start).clamp(0.0, *l);
        let (shape, integral) = if *kh == 0.0 && *kv == 0.0 {
            (0.0, 0.0)
        } else if x < e {
            (x / e, x * x / (2.0 * e))
        } else if x > l - e {
            ((l - x) / e, (l - e) - (l - x).powi(2) / (2.0 * e))
        } else {
            (1.0, e / 2.0 + (x - e))
        };
        psi += kh * integral;
        th += kv * integral;
        if s < start + l {
            return (psi, th, kh * shape, kv * shape);
        }
        start += l;
    }
    (psi, th, 0.0, 0.0)
}

/// The true state at one generator step.
struct Truth {
    t: f64,
    s: f64,
    lat: f64,
    lon: f64,
    h: f64,
    v_ned: V3,
    euler: V3,
    w_ib: V3,
    f_b: V3,
}

/// The whole run: `static_s` at rest, then the pipe at 2 m/s (± 0.3 m/s, 37 s period)
/// with smooth start and stop, then 10 s at rest; the tool rolls with the travel.
fn trajectory(lat0: f64, lon0: f64, heading0: f64, static_s: f64) -> Vec<Truth> {
    let pieces = [
        Piece(300.0, 0.0, 0.0),
        Piece(8.0 * 40f64.to_radians(), 1.0 / 8.0, 0.0),
        Piece(200.0, 0.0, 0.0),
        Piece(20.0 * 6f64.to_radians(), 0.0, -1.0 / 20.0),
        Piece(100.0, 0.0, 0.0),
        Piece(20.0 * 6f64.to_radians(), 0.0, 1.0 / 20.0),
        Piece(150.0, 0.0, 0.0),
        Piece(10.0 * 25f64.to_radians(), -1.0 / 10.0, 0.0),
        Piece(250.0, 0.0, 0.0),
    ];
    let length_m: f64 = pieces.iter().map(|p| p.0).sum();
    let (v_cruise, ramp_s, stop_s) = (2.0, 10.0, 8.0);
    // Speed and acceleration at t; the stop starts once what is left of the pipe is what
    // the stop covers (v·stop_s/2) and a metre.
    let mut out: Vec<Truth> = Vec::new();
    let (mut lat, mut lon, mut h) = (lat0, lon0, 10.0);
    let (mut s, mut v_prev) = (0.0, 0.0);
    let mut stop: Option<(f64, f64)> = None;
    let mut k = 0u64;
    let mut rest_until: Option<f64> = None;
    loop {
        let t = k as f64 * DT_S;
        let tm = t - static_s;
        let (v, a) = if tm <= 0.0 || rest_until.is_some() {
            (0.0, 0.0)
        } else if let Some((t_stop, v_stop)) = stop {
            // Half a cosine down to rest over stop_s (the step at stop_s gives 0 and 0).
            let w = std::f64::consts::PI / stop_s;
            (
                v_stop * 0.5 * (1.0 + (w * (t - t_stop)).cos()),
                -v_stop * 0.5 * w * (w * (t - t_stop)).sin(),
            )
        } else {
            let w = std::f64::consts::PI / ramp_s;
            let (up, dup) = if tm < ramp_s {
                (0.5 - 0.5 * (w * tm).cos(), 0.5 * w * (w * tm).sin())
            } else {
                (1.0, 0.0)
            };
            let p = 2.0 * std::f64::consts::PI / 37.0;
            let vc = v_cruise + 0.3 * (p * tm).sin();
            (up * vc, dup * vc + up * 0.3 * p * (p * tm).cos())
        };
        if k > 0 {
            s += 0.5 * (v + v_prev) * DT_S;
        }
        v_prev = v;
        if stop.is_none() && tm > 0.0 && s >= length_m - 0.5 * v * stop_s - 1.0 {
            stop = Some((t, v));
        }
        if let Some((t_stop, _)) = stop {
            if rest_until.is_none() && t - t_stop >= stop_s {
                rest_until = Some(t + 10.0);
            }
        }
        if rest_until.is_some_and(|end| t > end) {
            break;
        }
        let (psi, th, kh, kv) = pipe_at(&pieces, heading0, s);
        let (dpsi, dth) = (kh * v, kv * v);
        let u = [th.cos() * psi.cos(), th.cos() * psi.sin(), -th.sin()];
        let du = [
            -th.sin() * psi.cos() * dth - th.cos() * psi.sin() * dpsi,
            -th.sin() * psi.sin() * dth + th.cos() * psi.cos() * dpsi,
            -th.cos() * dth,
        ];
        let v_ned: V3 = std::array::from_fn(|i| v * u[i]);
        let (rm, rn) = radii(lat);
        let w_ie = [EARTH_RATE_RAD_S * lat.cos(), 0.0, -EARTH_RATE_RAD_S * lat.sin()];
        let w_en = [
            v_ned[1] / (rn + h),
            -v_ned[0] / (rm + h),
            -v_ned[1] * lat.tan() / (rn + h),
        ];
        let coriolis = cross(std::array::from_fn(|i| 2.0 * w_ie[i] + w_en[i]), v_ned);
        // f = v̇ + (2ω_ie + ω_en) × v − g (the navigation equation solved for f).
        let mut f_ned: V3 = std::array::from_fn(|i| a * u[i] + v * du[i] + coriolis[i]);
        f_ned[2] -= gravity(lat, h);
        let roll_per_m = 20f64.to_radians() * 2.0 * std::f64::consts::PI / 800.0;
        let roll = 10f64.to_radians() + 20f64.to_radians() * (2.0 * std::f64::consts::PI * s / 800.0).sin();
        let droll = roll_per_m * (2.0 * std::f64::consts::PI * s / 800.0).cos() * v;
        let c = c_nb(roll, th, psi);
        // ω_nb from the Euler rates (z-y-x), then ω_ib = ω_nb + C_bn (ω_ie + ω_en).
        let w_nb = [
            droll - dpsi * th.sin(),
            dth * roll.cos() + dpsi * roll.sin() * th.cos(),
            -dth * roll.sin() + dpsi * roll.cos() * th.cos(),
        ];
        let w_in_b = tr_mul(&c, std::array::from_fn(|i| w_ie[i] + w_en[i]));
        out.push(Truth {
            t,
            s,
            lat,
            lon,
            h,
            v_ned,
            euler: [roll, th, psi],
            w_ib: std::array::from_fn(|i| w_nb[i] + w_in_b[i]),
            f_b: tr_mul(&c, f_ned),
        });
        lat += v_ned[0] / (rm + h) * DT_S;
        lon += v_ned[1] / ((rn + h) * lat.cos()) * DT_S;
        h -= v_ned[2] * DT_S;
        k += 1;
    }
    out
}

#[derive(Clone, Copy, PartialEq)]
enum Form {
    Increments,
    Rates,
}

/// The IMU's mount on the tool: turned by `pitch_deg` about the tool's y axis, then
/// `yaw_deg` about its z axis (C_tool←imu = R_z(yaw) R_y(pitch)).
#[derive(Clone, Copy)]
struct Mount {
    pitch_deg: f64,
    yaw_deg: f64,
}

impl Mount {
    const ALIGNED: Mount = Mount {
        pitch_deg: 0.0,
        yaw_deg: 0.0,
    };

    /// A tool-frame vector in the IMU's axes: R_y(pitch)ᵀ R_z(yaw)ᵀ v.
    fn to_imu(self, v: V3) -> V3 {
        let (sy, cy) = self.yaw_deg.to_radians().sin_cos();
        let (sp, cp) = self.pitch_deg.to_radians().sin_cos();
        let w = [cy * v[0] + sy * v[1], -sy * v[0] + cy * v[1], v[2]];
        [cp * w[0] - sp * w[2], w[1], sp * w[0] + cp * w[2]]
    }
}

/// Writes the run folder: imu.csv at `imu_hz` in `form` from an IMU on `mount`, two
/// exact wheels at 50 Hz, truth (of the tool) at 10 Hz, AGMs every 300 m, run.toml with
/// the receiver fix (no `t`).
fn write_run(dir: &Path, form: Form, imu_hz: f64, mount: Mount) -> PathBuf {
    let (lat0, lon0, heading0, static_s) = (
        52.1f64.to_radians(),
        5.3f64.to_radians(),
        33f64.to_radians(),
        40.0,
    );
    let mut truth = trajectory(lat0, lon0, heading0, static_s);
    for x in &mut truth {
        x.w_ib = mount.to_imu(x.w_ib);
        x.f_b = mount.to_imu(x.f_b);
    }
    let run = dir.join(match form {
        Form::Increments => "outside_increments",
        Form::Rates => "outside_rates",
    });
    std::fs::create_dir_all(&run).unwrap();
    let step = (1.0 / imu_hz / DT_S).round() as usize;
    let mut imu = String::new();
    match form {
        Form::Rates => {
            imu.push_str("t,gx,gy,gz,ax,ay,az\n");
            for x in truth.iter().step_by(step) {
                let (w, f) = (x.w_ib, x.f_b);
                writeln!(
                    imu,
                    "{:.4},{:e},{:e},{:e},{:e},{:e},{:e}",
                    x.t, w[0], w[1], w[2], f[0], f[1], f[2]
                )
                .unwrap();
            }
        }
        Form::Increments => {
            imu.push_str("t,dthx,dthy,dthz,dvx,dvy,dvz\n");
            for k in (step..truth.len()).step_by(step) {
                // The trapezoid of the generator's steps over the interval that ends at t.
                let mut inc = [0.0; 6];
                for j in k - step..k {
                    for i in 0..3 {
                        inc[i] += 0.5 * (truth[j].w_ib[i] + truth[j + 1].w_ib[i]) * DT_S;
                        inc[i + 3] += 0.5 * (truth[j].f_b[i] + truth[j + 1].f_b[i]) * DT_S;
                    }
                }
                let row: Vec<String> = inc.iter().map(|x| format!("{x:e}")).collect();
                writeln!(imu, "{:.4},{}", truth[k].t, row.join(",")).unwrap();
            }
        }
    }
    std::fs::write(run.join("imu.csv"), imu).unwrap();
    let mut odometer = String::from("t,d1,d2\n");
    for x in truth.iter().step_by(20) {
        writeln!(odometer, "{:.3},{:.4},{:.4}", x.t, x.s, x.s).unwrap();
    }
    std::fs::write(run.join("odometer.csv"), odometer).unwrap();
    let mut csv = String::from("t,lat,lon,h,vn,ve,vd,roll,pitch,heading\n");
    for x in truth.iter().step_by(100) {
        let [r, p, y] = x.euler.map(f64::to_degrees);
        let v = x.v_ned;
        writeln!(
            csv,
            "{:.3},{:.10},{:.10},{:.4},{:.5},{:.5},{:.5},{r:.5},{p:.5},{:.5}",
            x.t,
            x.lat.to_degrees(),
            x.lon.to_degrees(),
            x.h,
            v[0],
            v[1],
            v[2],
            y.rem_euclid(360.0)
        )
        .unwrap();
    }
    std::fs::write(run.join("truth.csv"), csv).unwrap();
    let mut agm = String::from("t,id,lat,lon,h\n");
    let mut next_m = 300.0;
    for x in &truth {
        if x.s >= next_m && next_m < 900.0 {
            writeln!(
                agm,
                "{:.3},AGM{:.0},{:.10},{:.10},{:.3}",
                x.t,
                next_m,
                x.lat.to_degrees(),
                x.lon.to_degrees(),
                x.h
            )
            .unwrap();
            next_m += 300.0;
        }
    }
    std::fs::write(run.join("agm.csv"), agm).unwrap();
    let end = truth.last().unwrap();
    let toml = format!(
        "format_version = 1\n[start]\nlat = {}\nlon = {}\nh = 10.0\nheading = {}\nheading_std = 0.5\nstatic_s = {static_s}\n\
         [end]\nlat = {:.10}\nlon = {:.10}\nh = {:.3}\n\
         [imu]\ngyro_arw = 0.15\ngyro_bias_instability = 3\ngyro_bias_tau = 300\naccel_vrw = 0.03\n\
         accel_bias_instability = 50\naccel_bias_tau = 300\n[odometer]\nscale_std = 0.005\nnoise_std = 0.005\n\
         [agm]\nposition_std = 0.1\n",
        lat0.to_degrees(),
        lon0.to_degrees(),
        heading0.to_degrees(),
        end.lat.to_degrees(),
        end.lon.to_degrees(),
        end.h
    );
    std::fs::write(run.join("run.toml"), toml).unwrap();
    run
}

#[test]
fn exact_sensors_from_an_outside_generator_give_millimetres() {
    // With exact sensors what is left is numerical: the generator's 1 ms steps and the
    // engine's 10–5 ms ones on a smooth path (eased bends), and the filter's linearised
    // updates. Until session 15 the filter's INS step distance was its end velocity: half a
    // sample ahead of the wheels, read as odometer scale error; and a receiver fix at the
    // last odometer row was dropped.
    let dir = tempfile::tempdir().unwrap();
    // To look at the folders afterwards: OUTSIDE_GENERATOR_DIR=/some/dir.
    let base = std::env::var_os("OUTSIDE_GENERATOR_DIR").map_or(dir.path().to_path_buf(), PathBuf::from);
    // Bounds (m), forward and smoothed max: when written 0.0040 / 0.0012 for the
    // increments (0.049 / 0.0050 with the end velocity), 0.0150 / 0.0013 for the rates;
    // with the misalignment states (commit 24343aa) 0.0060 / 0.0012 and 0.0218 / 0.0013;
    // since the standstill test looks ahead (session 16) 0.0031 / 0.0012 and 0.0035 /
    // 0.0013: zero-velocity updates while the tool crept out of the launcher slower than
    // the threshold had held the INS back, read as a wheel scale error.
    for (form, hz, forward_max, smoothed_max) in [
        (Form::Increments, 100.0, 0.008, 0.003),
        (Form::Rates, 200.0, 0.008, 0.003),
    ] {
        let run = write_run(&base, form, hz, Mount::ALIGNED);
        let out = run.with_extension("out");
        run_ok(&run, &out, "threads", &["--quiet"], LIMIT);
        let c = counters(&out);
        assert_eq!(counter(&c, "filter", "references_unapplied"), 0);
        let forward = scored_horizontal(&out, &run, "trajectory", "max");
        let smoothed = scored_horizontal(&out, &run, "smoothed", "max");
        println!("{hz} Hz: forward max {forward:.4} m, smoothed max {smoothed:.4} m");
        assert!(forward < forward_max, "{hz} Hz: forward max {forward} m");
        assert!(smoothed < smoothed_max, "{hz} Hz: smoothed max {smoothed} m");
    }
}

#[test]
fn an_imu_turned_on_its_mount_is_found_and_the_pipe_axis_held() {
    // The IMU sits 0.5° pitched and −0.4° yawed on the tool, which rolls 10 ± 20°. The
    // wheels and the pipe go along the tool's axis, not the IMU's x: until session 15 the
    // non-holonomic constraint and the holds took the IMU's x for it (a Python version of
    // this generator: smoothed max 5.7 m for 0.5° of pitch, 0.9 m for 0.5° of yaw).
    let dir = tempfile::tempdir().unwrap();
    let base = std::env::var_os("OUTSIDE_GENERATOR_DIR").map_or(dir.path().to_path_buf(), PathBuf::from);
    let mount = Mount {
        pitch_deg: 0.5,
        yaw_deg: -0.4,
    };
    let run = write_run(&base, Form::Increments, 100.0, mount);
    let out = run.with_extension("mounted.out");
    run_ok(&run, &out, "threads", &["--quiet"], LIMIT);
    let smoothed = scored_horizontal(&out, &run, "smoothed", "max");
    println!("mounted 0.5° / −0.4°: smoothed max {smoothed:.4} m");
    // Exact sensors: what is left is the estimate's convergence, a few mm when written.
    assert!(smoothed < 0.02, "smoothed max {smoothed} m");
}
