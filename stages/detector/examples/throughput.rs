//! Cost per IMU sample of each detector method:
//! `cargo run --release -p pignav-detector --example throughput`.

use nalgebra::Vector3;
use pignav_core::imu::ImuIncrement;
use pignav_detector::{DetectorConfig, JunctionDetector, Method};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::time::Instant;

fn main() {
    let fs = 200.0;
    let dt = 1.0 / fs;
    let n = 2_000_000usize; // ~2.8 h of data
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let wn = Normal::new(0.0, 0.2).unwrap();
    let imu: Vec<ImuIncrement> = (1..=n)
        .map(|i| {
            let t = i as f64 * dt;
            let jolt = if i % 1200 < 6 { 3.0 } else { 0.0 };
            let f = Vector3::new(jolt + wn.sample(&mut rng), 0.1, -9.8 + wn.sample(&mut rng));
            let w = Vector3::new(0.35, 0.001 * wn.sample(&mut rng), 0.001);
            ImuIncrement {
                t_s: t,
                dt_s: dt,
                dtheta_rad: w * dt,
                dv_mps: f * dt,
            }
        })
        .collect();
    for method in [Method::FosAccel, Method::Wavelet, Method::Fused] {
        let cfg = DetectorConfig {
            method,
            ..DetectorConfig::default()
        };
        let mut d = JunctionDetector::new(cfg, fs).unwrap();
        let start = Instant::now();
        let mut events = 0usize;
        for (i, inc) in imu.iter().enumerate() {
            if i % 4 == 0 {
                d.push_odometer(inc.t_s, 2.0 * inc.t_s).unwrap();
            }
            d.push_imu(inc).unwrap();
            events += d.drain_events().len();
        }
        d.finish();
        let ns = start.elapsed().as_nanos() as f64 / n as f64;
        println!(
            "{method:?}: {ns:.1} ns per IMU sample ({events} events, window {} samples)",
            d.window_samples()
        );
    }
}
