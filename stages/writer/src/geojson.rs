//! `centreline.geojson`: the best track as an RFC 7946 LineString (`[lon, lat, alt]`),
//! thinned to one vertex per `spacing_m` of along-pipe distance, plus one Point per
//! positioned finding.

use pignav_core::runfolder::{partial_path, CsvRecord, CsvRowReader, FeatureOut, TrajectoryRow};
use pignav_core::InputError;
use serde_json::{json, Value};
use std::path::Path;

/// Writes the centreline of `track` and the `features` to `out`; returns the vertex count.
pub fn write_centreline(
    track: &Path,
    features: &[FeatureOut],
    spacing_m: f64,
    out: &Path,
) -> Result<usize, InputError> {
    let mut rows = CsvRowReader::open(track)?;
    rows.map_columns(TrajectoryRow::HEADER, 0)?;
    let mut coords: Vec<Value> = Vec::new();
    let mut last_kept: Option<f64> = None;
    let mut last: Option<TrajectoryRow> = None;
    while let Some(row) = rows.next_row() {
        let r = TrajectoryRow::parse(&row?)?;
        if last_kept.is_none_or(|d| (r.distance - d).abs() >= spacing_m) {
            coords.push(json!([r.lon, r.lat, r.h]));
            last_kept = Some(r.distance);
            last = None;
        } else {
            last = Some(r);
        }
    }
    if let Some(r) = last {
        coords.push(json!([r.lon, r.lat, r.h]));
    }
    let vertices = coords.len();
    let mut feats = vec![json!({
        "type": "Feature",
        "properties": {"name": "centreline", "source": track.file_name().and_then(|n| n.to_str()).unwrap_or("")},
        "geometry": {"type": "LineString", "coordinates": coords},
    })];
    for f in features {
        feats.push(json!({
            "type": "Feature",
            "properties": {"id": f.id, "kind": f.kind, "clock": f.clock, "distance": f.distance, "std_h": f.std_h, "t": f.t},
            "geometry": {"type": "Point", "coordinates": [f.lon, f.lat, f.h]},
        }));
    }
    let doc = json!({"type": "FeatureCollection", "features": feats});
    let tmp = partial_path(out);
    let text = serde_json::to_string(&doc).map_err(|e| InputError::file(out, e.to_string()))?;
    std::fs::write(&tmp, text).map_err(|e| InputError::file(out, format!("cannot write: {e}")))?;
    std::fs::rename(&tmp, out).map_err(|e| InputError::file(out, format!("cannot rename: {e}")))?;
    Ok(vertices)
}
