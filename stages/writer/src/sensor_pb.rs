//! Protobuf schemas and encoders of `run.mcap`'s raw sensor channels (`/imu`, `/odometer`).
//!
//! They are the only channels at the sensor rates (1 kHz of IMU increments), so they are
//! encoded as protobuf with the schema embedded in the file (a `FileDescriptorSet`, as
//! Foxglove and the `mcap` readers expect): 70 bytes and a handful of stores per IMU
//! sample, where the JSON form of the other channels cost ~200 bytes and a float
//! formatter per number. Field numbers are fixed here; a change is a new message name.

use prost::encoding::{double, encoded_len_varint, key_len};
use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

/// Protobuf message name of `/imu`.
pub const IMU_MESSAGE: &str = "pignav.ImuIncrement";
/// Protobuf message name of `/odometer`.
pub const ODOMETER_MESSAGE: &str = "pignav.Odometer";

/// One double field of a schema: `(name, number, repeated)`.
type Field = (&'static str, i32, bool);

/// `pignav.ImuIncrement`: t (s, end of the interval), dt (s), dtheta_rad and dv_mps (body
/// FRD, packed x, y, z).
const IMU_FIELDS: [Field; 4] = [
    ("t", 1, false),
    ("dt", 2, false),
    ("dtheta_rad", 3, true),
    ("dv_mps", 4, true),
];
/// `pignav.Odometer`: t (s) and d (cumulative distance of each wheel, m, packed).
const ODOMETER_FIELDS: [Field; 2] = [("t", 1, false), ("d", 2, true)];

fn descriptor_set(full_name: &str, fields: &[Field]) -> Vec<u8> {
    let (package, name) = full_name.split_once('.').unwrap_or(("", full_name));
    let field = |&(field_name, number, repeated): &Field| FieldDescriptorProto {
        name: Some(field_name.into()),
        json_name: Some(field_name.into()),
        number: Some(number),
        label: Some(if repeated {
            Label::Repeated
        } else {
            Label::Optional
        } as i32),
        r#type: Some(Type::Double as i32),
        ..Default::default()
    };
    FileDescriptorSet {
        file: vec![FileDescriptorProto {
            name: Some(format!("{package}/{name}.proto")),
            package: Some(package.into()),
            message_type: vec![DescriptorProto {
                name: Some(name.into()),
                field: fields.iter().map(field).collect(),
                ..Default::default()
            }],
            syntax: Some("proto3".into()),
            ..Default::default()
        }],
    }
    .encode_to_vec()
}

/// The `FileDescriptorSet` of [`IMU_MESSAGE`].
pub fn imu_schema() -> Vec<u8> {
    descriptor_set(IMU_MESSAGE, &IMU_FIELDS)
}

/// The `FileDescriptorSet` of [`ODOMETER_MESSAGE`].
pub fn odometer_schema() -> Vec<u8> {
    descriptor_set(ODOMETER_MESSAGE, &ODOMETER_FIELDS)
}

/// `pignav.ImuIncrement` as a reader generated from the embedded schema declares it (the
/// encoder above writes the same fields without building one).
#[derive(Clone, PartialEq, prost::Message)]
pub struct ImuIncrementMsg {
    #[prost(double, tag = "1")]
    pub t: f64,
    #[prost(double, tag = "2")]
    pub dt: f64,
    #[prost(double, repeated, tag = "3")]
    pub dtheta_rad: Vec<f64>,
    #[prost(double, repeated, tag = "4")]
    pub dv_mps: Vec<f64>,
}

/// `pignav.Odometer` as a generated reader declares it.
#[derive(Clone, PartialEq, prost::Message)]
pub struct OdometerMsg {
    #[prost(double, tag = "1")]
    pub t: f64,
    #[prost(double, repeated, tag = "2")]
    pub d: Vec<f64>,
}

/// Length of a packed repeated double field of `n` values.
fn packed_len(tag: u32, n: usize) -> usize {
    key_len(tag) + encoded_len_varint(8 * n as u64) + 8 * n
}

/// Encodes one IMU increment into `buf` (cleared first).
pub fn encode_imu(t_s: f64, dt_s: f64, dtheta_rad: &[f64; 3], dv_mps: &[f64; 3], buf: &mut Vec<u8>) {
    buf.clear();
    buf.reserve(2 * (key_len(1) + 8) + 2 * packed_len(3, 3));
    double::encode(1, &t_s, buf);
    double::encode(2, &dt_s, buf);
    double::encode_packed(3, dtheta_rad, buf);
    double::encode_packed(4, dv_mps, buf);
}

/// Encodes one odometer row (the valid wheels' distances) into `buf` (cleared first).
pub fn encode_odometer(t_s: f64, d_m: &[f64], buf: &mut Vec<u8>) {
    buf.clear();
    buf.reserve(key_len(1) + 8 + packed_len(2, d_m.len()));
    double::encode(1, &t_s, buf);
    double::encode_packed(2, d_m, buf);
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost_types::FileDescriptorSet;

    #[test]
    fn imu_and_odometer_decode_bit_for_bit_with_a_generated_reader() {
        let mut buf = Vec::new();
        let (dth, dv) = (
            [-6.8e-7, 5.15e-7, f64::MIN_POSITIVE],
            [1.17e-5, -0.0, -0.009791901906415159],
        );
        encode_imu(60.003, 0.001, &dth, &dv, &mut buf);
        assert_eq!(buf.len(), 70, "2 × (key + 8) + 2 × (key + len + 24)");
        let m = ImuIncrementMsg::decode(buf.as_slice()).unwrap();
        assert_eq!(
            (m.t.to_bits(), m.dt.to_bits()),
            (60.003f64.to_bits(), 0.001f64.to_bits())
        );
        assert_eq!(
            m.dtheta_rad.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            dth.map(f64::to_bits)
        );
        assert_eq!(
            m.dv_mps.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            dv.map(f64::to_bits)
        );
        encode_odometer(12.5, &[1.25, 1.5, 1.75], &mut buf);
        let o = OdometerMsg::decode(buf.as_slice()).unwrap();
        assert_eq!((o.t, o.d), (12.5, vec![1.25, 1.5, 1.75]));
    }

    #[test]
    fn schemas_name_the_message_and_its_fields() {
        let set = FileDescriptorSet::decode(imu_schema().as_slice()).unwrap();
        let file = &set.file[0];
        assert_eq!(file.package(), "pignav");
        let msg = &file.message_type[0];
        assert_eq!(format!("{}.{}", file.package(), msg.name()), IMU_MESSAGE);
        let fields: Vec<(&str, i32, bool)> = msg
            .field
            .iter()
            .map(|f| (f.name(), f.number(), f.label() == Label::Repeated))
            .collect();
        assert_eq!(fields, IMU_FIELDS.to_vec());
        let set = FileDescriptorSet::decode(odometer_schema().as_slice()).unwrap();
        assert_eq!(set.file[0].message_type[0].name(), "Odometer");
        assert_eq!(set.file[0].message_type[0].field.len(), ODOMETER_FIELDS.len());
    }
}
