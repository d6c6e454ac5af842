//! Detector configuration (a `[detector]` table of pignav.toml).

use serde::{Deserialize, Serialize};

/// Which detector runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The chapter: FOS on the along-axis accelerometer alone.
    FosAccel,
    /// db8, 4 levels, soft threshold, amplitude of the detail band.
    Wavelet,
    /// Gyro turn rate for bends, FOS accel jolt for welds, odometer speed gate and
    /// joint-length prior for welds.
    #[default]
    Fused,
}

/// Every threshold is relative to a noise floor estimated online; the only absolute
/// figures are physical floors (a rate no pipe bend is below, a duration no weld exceeds).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DetectorConfig {
    pub method: Method,
    /// FOS segment length (s). 0.16 s holds a 20–50 ms jolt with room for its ringing.
    pub window_s: f64,
    /// Hop between window starts (s); only the central hop of each window is kept.
    pub hop_s: f64,
    /// FOS candidate band (Hz): below it lie speed changes and gravity, which FOS leaves
    /// out by construction (the chapter's low-frequency rejection).
    pub fos_min_freq_hz: f64,
    pub fos_max_freq_hz: f64,
    /// Frequency grid step (Hz); 0 means 1/window_s.
    pub fos_freq_step_hz: f64,
    /// FOS term budget (not counting the constant).
    pub fos_max_terms: usize,
    /// FOS MSE-ratio stop (0 disables).
    pub fos_mse_ratio: f64,
    /// FOS white-Gaussian-noise stop (Q < 4/(N+1)·MSE).
    pub fos_wgn_stop: bool,
    /// Wavelet window (s), rounded up to a multiple of 2^levels samples.
    pub wavelet_window_s: f64,
    pub wavelet_levels: usize,
    /// Multiplier on the universal threshold σ√(2 ln n).
    pub wavelet_threshold_scale: f64,
    /// Centred moving average of the body y/z gyro before the turn-rate magnitude (s).
    pub gyro_smooth_s: f64,
    /// Noise-floor memory (s of hops) and refresh interval (s).
    pub floor_window_s: f64,
    pub floor_update_s: f64,
    /// Memory of the fast accel floor (s), which tracks vibration rising with speed.
    pub floor_fast_s: f64,
    /// Data needed before any threshold exists (s); until then all is straight pipe.
    pub floor_min_s: f64,
    /// Accel threshold: median + k·1.4826·MAD of the window amplitude ...
    pub accel_k_mad: f64,
    /// ... and at least z times the median raw in-window standard deviation (5: a Gaussian
    /// sample passes 5σ about once an hour at 200 Hz).
    pub accel_z_sigma: f64,
    /// ... and at least this (m/s²): a physical floor, far below a weld jolt of a few
    /// m/s², that keeps a quiet sensor from calling its own noise a junction.
    pub accel_min_threshold_mps2: f64,
    /// Gyro threshold: median + k·1.4826·MAD of the turn-rate magnitude ...
    pub gyro_k_mad: f64,
    /// ... and at least this (rad/s). A factory bend turns at rad/s, but a field bend of
    /// 0.5–5° over 10–20 m turns at 0.6–35 mrad/s at 1–3 m/s, and a missed bend corrupts
    /// the filter's heading hold: 1.5 mrad/s is ~10σ of the 0.1 s mean of an industrial
    /// MEMS gyro (ARW 0.15°/√h), and the learned floor rises above vibration.
    pub bend_min_rate_rad_s: f64,
    /// Fused: a junction opened by the gyro is a bend only if its turn, integrated in a
    /// roll-free frame, is at least this (rad) ...
    pub bend_min_coherent_angle_rad: f64,
    /// ... and at least this fraction of ∫|turn rate|: a real bend turns about one
    /// axis, vibration and noise about random ones (their ∫|rate| grows, the vector
    /// sum does not). A rejected junction emits only the welds found inside it.
    pub bend_min_coherence: f64,
    /// Fused: once a bend is open it stays active while the turn rate exceeds this
    /// fraction of the gyro threshold (hysteresis: a field bend whose rate hovers near
    /// the threshold is one bend, not several). 0.3, not 0.75: the span then follows the
    /// easement out (the filter holds straight what is outside the span: a 4° bend over
    /// 40–100 m at 1–3 m/s left the smoothed track 0.12 m off at 0.75, 0.06 m at 0.3).
    pub bend_hold_fraction: f64,
    /// ... and above median + k·1.4826·MAD of the straight pipe's turn rate, whatever
    /// the fraction: with vibration 0.3 of the threshold lies inside the noise, and a
    /// synthetic bend stayed open 0.28 s past its end (0.14 s with k = 4). 6 kept it
    /// within 0.1 s but, in the simulator's quiet gyros, gave back half of what 0.3 won.
    pub bend_hold_k_mad: f64,
    /// Fused: girth welds inside a bend are reported as weld events of their own (the
    /// pipe tally needs every weld; the bend alone would swallow them).
    pub welds_inside_bends: bool,
    /// Exceedances closer than this merge into one junction (s).
    pub merge_gap_s: f64,
    /// Construction fails if the derived worst-case watermark lag exceeds this (s).
    pub max_latency_s: f64,
    /// Fused: an accel-only junction's span is trimmed to the samples whose amplitude is
    /// at least this fraction of its peak (0 disables). The window fit spreads a 10–100 ms
    /// jolt over the window, and a quiet sensor's low threshold lets that spread through:
    /// trimming puts the span back on the jolt itself.
    pub weld_span_peak_fraction: f64,
    /// Accel-only junctions up to this long are welds, longer ones fittings (s).
    pub weld_max_duration_s: f64,
    /// A junction whose integrated turn exceeds this is a bend (rad).
    pub bend_min_angle_rad: f64,
    /// Fused: accel exceedances below this odometer speed are ignored (m/s).
    pub min_speed_mps: f64,
    /// Span of the odometer speed estimate (s).
    pub speed_window_s: f64,
    /// Fused: joint length prior (m), run.toml `[pipe] joint_length_m`; 0 disables.
    pub joint_length_m: f64,
    /// Distance tolerance around the expected next weld (m).
    pub weld_prior_tolerance_m: f64,
    /// Accel threshold factor near an expected weld, and away from one.
    pub weld_prior_in_factor: f64,
    pub weld_prior_out_factor: f64,
    /// Odometer and attitude history kept for look-ups (samples).
    pub odo_buffer_len: usize,
    pub attitude_buffer_len: usize,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            method: Method::Fused,
            window_s: 0.16,
            hop_s: 0.04,
            fos_min_freq_hz: 6.0,
            fos_max_freq_hz: 60.0,
            fos_freq_step_hz: 0.0,
            fos_max_terms: 8,
            fos_mse_ratio: 0.0,
            fos_wgn_stop: true,
            wavelet_window_s: 0.32,
            wavelet_levels: 4,
            wavelet_threshold_scale: 1.0,
            gyro_smooth_s: 0.1,
            floor_window_s: 30.0,
            floor_update_s: 2.0,
            floor_fast_s: 1.0,
            floor_min_s: 2.0,
            accel_k_mad: 8.0,
            accel_z_sigma: 5.0,
            accel_min_threshold_mps2: 0.25,
            gyro_k_mad: 8.0,
            bend_min_rate_rad_s: 0.0015,
            bend_min_coherent_angle_rad: 0.2f64.to_radians(),
            bend_min_coherence: 0.5,
            bend_hold_fraction: 0.3,
            bend_hold_k_mad: 4.0,
            welds_inside_bends: true,
            merge_gap_s: 0.1,
            max_latency_s: 0.5,
            weld_span_peak_fraction: 0.3,
            weld_max_duration_s: 0.3,
            bend_min_angle_rad: 2f64.to_radians(),
            min_speed_mps: 0.1,
            speed_window_s: 0.5,
            joint_length_m: 12.2,
            weld_prior_tolerance_m: 1.0,
            weld_prior_in_factor: 0.75,
            weld_prior_out_factor: 1.0,
            odo_buffer_len: 4096,
            attitude_buffer_len: 4096,
        }
    }
}
