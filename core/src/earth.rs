//! WGS84 Earth model in the local-level NED frame.
//!
//! Equations from Groves, *Principles of GNSS, Inertial, and Multisensor Integrated
//! Navigation Systems*, 2nd ed. (chapter 2), which match Noureldin et al. (2013) ch. 2.
//! Gravity is the normal gravity along the ellipsoid normal (down); the north component
//! of the height-dependent plumb-line curvature (< 1e-6 g at pipeline heights) is left out
//! on purpose, identically in the simulator and the mechanization.

use nalgebra::Vector3;

/// WGS84 semi-major axis (m).
pub const A_M: f64 = 6_378_137.0;
/// WGS84 flattening.
pub const F: f64 = 1.0 / 298.257_223_563;
/// WGS84 first eccentricity squared.
pub const E2: f64 = F * (2.0 - F);
/// WGS84 semi-minor axis (m).
pub const B_M: f64 = A_M * (1.0 - F);
/// Earth rotation rate (rad/s).
pub const OMEGA_IE: f64 = 7.292_115e-5;
/// WGS84 Earth gravitational constant (m^3/s^2).
pub const GM: f64 = 3.986_004_418e14;
/// Normal gravity at the equator (m/s^2), Somigliana.
const GAMMA_E: f64 = 9.780_325_335_9;
/// Somigliana constant k.
const SOMIGLIANA_K: f64 = 0.001_931_852_652_41;

/// Earth quantities that depend on latitude and height only, from one `sin_cos` and one
/// `sqrt`: a mechanization step needs the radii, gravity, Earth and transport rate all at
/// the same midpoint, and recomputing sin L for each cost five transcendental calls.
/// The free functions below are thin wrappers over it, so the simulator and the
/// mechanization evaluate the same expressions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalEarth {
    pub lat_rad: f64,
    pub h_m: f64,
    pub sin_lat: f64,
    pub cos_lat: f64,
    /// R_M (m), on the ellipsoid (add `h_m` for the point).
    pub meridian_radius_m: f64,
    /// R_N (m), on the ellipsoid (add `h_m` for the point).
    pub transverse_radius_m: f64,
    /// Normal gravity magnitude (m/s^2) at (lat, h).
    pub gravity_mps2: f64,
}

/// sqrt(1 − e² sin²L) and the radii (R_M, R_N) from sin²L. Groves eq. 2.105–2.106.
fn radii_from_sin2(s2: f64) -> (f64, f64, f64) {
    let d = 1.0 - E2 * s2;
    let q = d.sqrt();
    // d^1.5 as d·√d: the same value to an ulp, a fraction of the cost of powf.
    (q, A_M * (1.0 - E2) / (d * q), A_M / q)
}

/// Normal gravity from sin²L, sqrt(1 − e² sin²L) and h. Somigliana on the ellipsoid,
/// Groves eq. 2.134; height correction Groves eq. 2.139.
fn gravity_from_sin2(s2: f64, q: f64, h_m: f64) -> f64 {
    let g0 = GAMMA_E * (1.0 + SOMIGLIANA_K * s2) / q;
    let m = OMEGA_IE * OMEGA_IE * A_M * A_M * B_M / GM;
    g0 * (1.0 - 2.0 / A_M * (1.0 + F + m - 2.0 * F * s2) * h_m + 3.0 * h_m * h_m / (A_M * A_M))
}

impl LocalEarth {
    pub fn new(lat_rad: f64, h_m: f64) -> Self {
        let (sin_lat, cos_lat) = lat_rad.sin_cos();
        let s2 = sin_lat * sin_lat;
        let (q, rm, rn) = radii_from_sin2(s2);
        Self {
            lat_rad,
            h_m,
            sin_lat,
            cos_lat,
            meridian_radius_m: rm,
            transverse_radius_m: rn,
            gravity_mps2: gravity_from_sin2(s2, q, h_m),
        }
    }

    /// Gravity vector in NED (m/s^2): normal gravity along +down.
    pub fn gravity_ned(&self) -> Vector3<f64> {
        Vector3::new(0.0, 0.0, self.gravity_mps2)
    }

    /// ω_ie^n (rad/s). Groves eq. 5.41.
    pub fn earth_rate_ned(&self) -> Vector3<f64> {
        Vector3::new(OMEGA_IE * self.cos_lat, 0.0, -OMEGA_IE * self.sin_lat)
    }

    /// ω_en^n (rad/s) for a NED velocity. Groves eq. 5.44; tan L as sin L / cos L (within
    /// an ulp of `tan`, on a term of ~1e-10 rad/s).
    pub fn transport_rate_ned(&self, v_ned: &Vector3<f64>) -> Vector3<f64> {
        let rn = self.transverse_radius_m + self.h_m;
        let rm = self.meridian_radius_m + self.h_m;
        Vector3::new(
            v_ned.y / rn,
            -v_ned.x / rm,
            -v_ned.y * (self.sin_lat / self.cos_lat) / rn,
        )
    }

    /// (L̇, λ̇, ḣ) for a NED velocity. Groves eq. 5.56.
    pub fn geodetic_rates(&self, v_ned: &Vector3<f64>) -> Vector3<f64> {
        let rn = self.transverse_radius_m + self.h_m;
        let rm = self.meridian_radius_m + self.h_m;
        Vector3::new(v_ned.x / rm, v_ned.y / (rn * self.cos_lat), -v_ned.z)
    }
}

/// Meridian (north-south) radius of curvature R_M (m). Groves eq. 2.105.
pub fn meridian_radius_m(lat_rad: f64) -> f64 {
    radii_from_sin2(lat_rad.sin().powi(2)).1
}

/// Transverse (prime vertical) radius of curvature R_N (m). Groves eq. 2.106.
pub fn transverse_radius_m(lat_rad: f64) -> f64 {
    radii_from_sin2(lat_rad.sin().powi(2)).2
}

/// Normal gravity magnitude (m/s^2) at latitude and ellipsoidal height.
/// Somigliana on the ellipsoid, Groves eq. 2.134; height correction Groves eq. 2.139.
pub fn normal_gravity(lat_rad: f64, h_m: f64) -> f64 {
    let s2 = lat_rad.sin().powi(2);
    gravity_from_sin2(s2, radii_from_sin2(s2).0, h_m)
}

/// Gravity vector in NED (m/s^2): normal gravity along +down.
pub fn gravity_ned(lat_rad: f64, h_m: f64) -> Vector3<f64> {
    Vector3::new(0.0, 0.0, normal_gravity(lat_rad, h_m))
}

/// Earth rotation rate resolved in NED, ω_ie^n (rad/s). Groves eq. 5.41.
pub fn earth_rate_ned(lat_rad: f64) -> Vector3<f64> {
    Vector3::new(OMEGA_IE * lat_rad.cos(), 0.0, -OMEGA_IE * lat_rad.sin())
}

/// Transport rate ω_en^n (rad/s) of the NED frame moving over the ellipsoid. Groves eq. 5.44.
pub fn transport_rate_ned(lat_rad: f64, h_m: f64, v_ned: &Vector3<f64>) -> Vector3<f64> {
    LocalEarth::new(lat_rad, h_m).transport_rate_ned(v_ned)
}

/// Time derivative of (lat, lon, h) for a NED velocity. Groves eq. 5.56.
pub fn geodetic_rates(lat_rad: f64, h_m: f64, v_ned: &Vector3<f64>) -> Vector3<f64> {
    LocalEarth::new(lat_rad, h_m).geodetic_rates(v_ned)
}

/// Geodetic (lat, lon in rad, h in m) to ECEF (m). Groves eq. 2.112.
pub fn geodetic_to_ecef(lat_rad: f64, lon_rad: f64, h_m: f64) -> Vector3<f64> {
    let rn = transverse_radius_m(lat_rad);
    let (sl, cl) = lat_rad.sin_cos();
    let (so, co) = lon_rad.sin_cos();
    Vector3::new(
        (rn + h_m) * cl * co,
        (rn + h_m) * cl * so,
        ((1.0 - E2) * rn + h_m) * sl,
    )
}

/// ECEF (m) to geodetic (lat, lon in rad, h in m), iterated to sub-micrometre.
pub fn ecef_to_geodetic(r: &Vector3<f64>) -> (f64, f64, f64) {
    let lon = r.y.atan2(r.x);
    let p = (r.x * r.x + r.y * r.y).sqrt();
    let mut lat = r.z.atan2(p * (1.0 - E2));
    let mut h = 0.0;
    for _ in 0..10 {
        let rn = transverse_radius_m(lat);
        h = p / lat.cos() - rn;
        let next = r.z.atan2(p * (1.0 - E2 * rn / (rn + h)));
        let done = (next - lat).abs() < 1e-15;
        lat = next;
        if done {
            break;
        }
    }
    (lat, lon, h)
}

/// A local north-east-down grid anchored at a geodetic origin, used for scoring and
/// for plotting: exact (through ECEF), not a flat-Earth approximation.
#[derive(Debug, Clone, Copy)]
pub struct LocalGrid {
    origin_ecef: Vector3<f64>,
    c_en: nalgebra::Matrix3<f64>,
}

impl LocalGrid {
    /// Grid with its origin at (lat, lon, h).
    pub fn new(lat_rad: f64, lon_rad: f64, h_m: f64) -> Self {
        let (sl, cl) = lat_rad.sin_cos();
        let (so, co) = lon_rad.sin_cos();
        // Rows are N, E, D resolved in ECEF. Groves eq. 2.150.
        let c_en = nalgebra::Matrix3::new(-sl * co, -sl * so, cl, -so, co, 0.0, -cl * co, -cl * so, -sl);
        Self {
            origin_ecef: geodetic_to_ecef(lat_rad, lon_rad, h_m),
            c_en,
        }
    }

    /// NED coordinates (m) of a geodetic point relative to the origin.
    pub fn to_ned(&self, lat_rad: f64, lon_rad: f64, h_m: f64) -> Vector3<f64> {
        self.c_en * (geodetic_to_ecef(lat_rad, lon_rad, h_m) - self.origin_ecef)
    }

    /// Geodetic point (rad, rad, m) of NED coordinates relative to the origin.
    pub fn to_geodetic(&self, ned: &Vector3<f64>) -> (f64, f64, f64) {
        ecef_to_geodetic(&(self.origin_ecef + self.c_en.transpose() * ned))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gravity_matches_published_normal_gravity() {
        // WGS84 normal gravity: 9.7803253359 at the equator, 9.8321849378 at the poles.
        assert!((normal_gravity(0.0, 0.0) - 9.780_325_335_9).abs() < 1e-10);
        assert!((normal_gravity(std::f64::consts::FRAC_PI_2, 0.0) - 9.832_184_937_8).abs() < 1e-8);
        // Free-air gradient about -3.086e-6 s^-2 per metre.
        let grad = normal_gravity(0.8, 1000.0) - normal_gravity(0.8, 0.0);
        assert!((grad / 1000.0 + 3.086e-6).abs() < 0.01e-6, "{grad}");
    }

    #[test]
    fn local_earth_matches_the_closed_forms() {
        for &(lat_deg, h) in &[
            (0.0f64, 0.0),
            (45.0, 80.0),
            (-33.9, -20.0),
            (62.0, 4000.0),
            (89.9, 10.0),
        ] {
            let lat = lat_deg.to_radians();
            let e = LocalEarth::new(lat, h);
            let d = 1.0 - E2 * lat.sin().powi(2);
            // Groves eq. 2.105 with powf, the form d·√d replaces: equal to a few ulp.
            let rm_pow = A_M * (1.0 - E2) / d.powf(1.5);
            assert!((e.meridian_radius_m - rm_pow).abs() <= 4.0 * f64::EPSILON * rm_pow);
            assert_eq!(e.meridian_radius_m, meridian_radius_m(lat));
            assert_eq!(e.transverse_radius_m, transverse_radius_m(lat));
            assert_eq!(e.gravity_mps2, normal_gravity(lat, h));
            assert_eq!(e.earth_rate_ned(), earth_rate_ned(lat));
            let v = Vector3::new(3.0, -2.0, 0.1);
            let rn = A_M / d.sqrt() + h;
            // tan L from sin/cos against tan: the down transport rate to 4 ulp.
            let wd = -v.y * lat.tan() / rn;
            assert!((e.transport_rate_ned(&v).z - wd).abs() <= 4.0 * f64::EPSILON * wd.abs());
            assert_eq!(e.geodetic_rates(&v).y, v.y / (rn * lat.cos()));
        }
    }

    #[test]
    fn ecef_round_trip_is_sub_micrometre() {
        for &(lat, lon, h) in &[
            (45.0f64, -75.0f64, 80.0),
            (-33.9, 151.2, -20.0),
            (89.0, 10.0, 4000.0),
        ] {
            let r = geodetic_to_ecef(lat.to_radians(), lon.to_radians(), h);
            let (la, lo, hh) = ecef_to_geodetic(&r);
            assert!((la - lat.to_radians()).abs() * A_M < 1e-6);
            assert!((lo - lon.to_radians()).abs() * A_M < 1e-6);
            assert!((hh - h).abs() < 1e-6);
        }
    }

    #[test]
    fn local_grid_matches_radii_for_small_offsets() {
        let lat = 45f64.to_radians();
        let grid = LocalGrid::new(lat, 0.0, 0.0);
        let dlat = 1e-5;
        let ned = grid.to_ned(lat + dlat, 0.0, 0.0);
        assert!((ned.x - dlat * meridian_radius_m(lat)).abs() < 1e-3);
        let back = grid.to_geodetic(&ned);
        assert!((back.0 - lat - dlat).abs() < 1e-13);
    }
}
