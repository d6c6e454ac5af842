//! Error models produce the spec'd statistics; weld jolts have the spec'd shape.

use nalgebra::Vector3;
use pignav_core::imu::ImuIncrement;
use pignav_core::runfolder::ImuSpec;
use pignav_sim::sensors::imu_spec;
use pignav_sim::{load_scenario, ImuErrorModel, OdometerModel, Trajectory};

#[test]
fn imu_white_noise_and_bias_follow_the_spec() {
    let mut m = load_scenario("pipeline").unwrap().imu;
    // A long correlation time keeps the bias constant over the test: white noise alone
    // varies from increment to increment.
    m.gyro_bias_tau = 1e6;
    m.accel_bias_tau = 1e6;
    let spec: ImuSpec = imu_spec(&m);
    let dt = 0.0025;
    let n = 40_000;
    let (mut sum, mut sum2) = (Vector3::zeros(), Vector3::zeros());
    let mut diff2 = 0.0;
    let mut prev: Option<f64> = None;
    let mut model = ImuErrorModel::new(&m, 5);
    for k in 0..n {
        let clean = ImuIncrement {
            t_s: k as f64 * dt,
            dt_s: dt,
            ..Default::default()
        };
        let x = model.corrupt_increment(&clean);
        sum += x.dtheta_rad;
        sum2 += x.dtheta_rad.component_mul(&x.dtheta_rad);
        if let Some(p) = prev {
            diff2 += (x.dv_mps.x - p).powi(2);
        }
        prev = Some(x.dv_mps.x);
    }
    let mean = sum / n as f64;
    let sd = (sum2 / n as f64 - mean.component_mul(&mean)).map(f64::sqrt);
    let expect = spec.gyro_arw_rad_per_sqrt_s() * dt.sqrt();
    for i in 0..3 {
        assert!(
            (sd[i] / expect - 1.0).abs() < 0.03,
            "gyro σ {} vs {expect}",
            sd[i]
        );
    }
    // Successive differences of white noise have variance 2σ².
    let vrw = (diff2 / (n - 1) as f64 / 2.0).sqrt();
    let expect = spec.accel_vrw_m_per_s_sqrt_s() * dt.sqrt();
    assert!((vrw / expect - 1.0).abs() < 0.03, "accel σ {vrw} vs {expect}");
    // Bias draws over many seeds have σ = bias instability.
    let var: f64 = (0..400)
        .map(|seed| ImuErrorModel::new(&m, seed).biases().0.norm_squared() / 3.0)
        .sum::<f64>()
        / 400.0;
    let ratio = var.sqrt() / spec.gyro_bias_rad_s();
    assert!((ratio - 1.0).abs() < 0.1, "bias σ ratio {ratio}");
}

#[test]
fn odometer_scale_and_quantisation() {
    let sc = load_scenario("corridor").unwrap();
    let odo = OdometerModel::new(&sc.odometer, &[], 9, true);
    let k = odo.scale_errors()[0];
    let r = odo.reading_m(0, 100.0, 50.0, 0.0);
    // Pulse quantisation floors to whole pulses.
    let pulses = r / sc.odometer.pulse_m;
    assert!((pulses - pulses.round()).abs() < 1e-6);
    assert!((r - 50.0 * (1.0 + k)).abs() <= sc.odometer.pulse_m + 1e-12);
    // After a right turn of 90°, the left wheel (offset −0.2 m) ran 0.2·π/2 farther.
    let exact = OdometerModel::new(&sc.odometer, &[], 9, false);
    let half_pi = std::f64::consts::FRAC_PI_2;
    assert!(
        (exact.reading_m(0, 1.0, 10.0, half_pi) - exact.reading_m(1, 1.0, 10.0, half_pi) - 0.4 * half_pi)
            .abs()
            < 1e-12
    );
}

#[test]
fn weld_jolts_are_short_smooth_pulses() {
    let mut sc = load_scenario("pipeline-short").unwrap();
    sc.motion.as_mut().unwrap().duration_s = 60.0;
    sc.start.static_s = 2.0;
    let tr = Trajectory::new(&sc);
    let dt = tr.imu_dt_s();
    let welds: Vec<_> = tr.plan().junctions.iter().filter(|j| j.kind == "weld").collect();
    assert!(welds.len() >= 5);
    for w in welds {
        let samples = (w.t_end_s - w.t_start_s) / dt;
        assert!(samples >= 10.0, "weld lasts {samples} samples");
        let (mut peak, mut h_peak) = (0.0f64, 0.0f64);
        let h0 = tr.state_at(w.t_start_s).h_m;
        let mut t = w.t_start_s;
        while t <= w.t_end_s {
            let st = tr.state_at(t);
            peak = peak.max(st.a_ned.z.abs());
            h_peak = h_peak.max(st.h_m - h0);
            t += dt / 4.0;
        }
        let v = tr.state_at(w.t_start_s).speed_mps;
        // Peak vertical acceleration of a 1 mm, 0.1 m bump: |P''(½)|·A·v²/L² = 40·A·v²/L².
        let expect = 40.0 * 1e-3 * v * v / 0.01;
        assert!(
            peak > 0.5 * expect && peak < 1.5 * expect,
            "peak {peak} m/s² at {v} m/s"
        );
        assert!(h_peak > 0.9e-3 && h_peak < 1.1e-3, "bump height {h_peak}");
    }
}

#[test]
fn scenario_file_errors_name_the_file_line_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("line.toml");
    std::fs::write(
        &p,
        "kind = \"pipeline\"\n[motion]\nlength_m = 2000\nspeed_max_mps = 0.5\n",
    )
    .unwrap();
    let e = load_scenario(p.to_str().unwrap()).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "{}:4: field 'motion.speed_max_mps': 0.5 is outside [1, 20]",
            p.display()
        )
    );
    std::fs::write(&p, "kind = \"pipeline\"\n[motion]\nlength_m = 2000\n").unwrap();
    let sc = load_scenario(p.to_str().unwrap()).unwrap();
    assert_eq!(sc.motion.unwrap().length_m, 2000.0);
}

#[test]
fn noisy_stream_differs_from_clean_by_noise_only() {
    let mut sc = load_scenario("static").unwrap();
    sc.start.static_s = 5.0;
    let tr = Trajectory::new(&sc);
    let clean: Vec<_> = tr.increments().collect();
    let noisy: Vec<_> = tr
        .increments_with_errors(ImuErrorModel::new(&sc.imu, 2))
        .collect();
    assert_eq!(clean.len(), noisy.len());
    let spec = imu_spec(&sc.imu);
    let dt = tr.imu_dt_s();
    let rms = (clean
        .iter()
        .zip(&noisy)
        .map(|(c, n)| (n.dtheta_rad - c.dtheta_rad).norm_squared() / 3.0)
        .sum::<f64>()
        / clean.len() as f64)
        .sqrt();
    // White noise dominates the bias over one increment by ~1000×.
    let expect = spec.gyro_arw_rad_per_sqrt_s() * dt.sqrt();
    assert!((rms / expect - 1.0).abs() < 0.05, "{rms} vs {expect}");
    let odo: Vec<_> = pignav_sim::OdometerSamples::new(
        &tr,
        OdometerModel::new(&sc.odometer, &[], 2, false),
        sc.rates.odometer_hz,
        0.0,
    )
    .collect();
    assert_eq!(odo.len(), 501);
    assert!(odo.iter().all(|r| r.distances() == [0.0, 0.0, 0.0]));
}
