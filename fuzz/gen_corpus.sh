#!/usr/bin/env bash
# Writes the seed corpora under fuzz/corpus/<target>/: small valid files of every kind
# (FORMATS.md; stages/ingest/src/udp.rs for the frames) and malformed variants of each.
# Deterministic; re-run after a format change.
set -euo pipefail
cd "$(dirname "$0")"
C=corpus
# Only the named seeds: the minimised fuzzer corpus (40-hex names, see README.md) stays.
mkdir -p "$C"/{run_toml,imu_csv,odometer_csv,csv_records,udp_frame}
find "$C" -type f -regextype posix-extended ! -regex '.*/[0-9a-f]{40}' -delete

seed() { # seed TARGET NAME CONTENT (printf format, no arguments)
    # shellcheck disable=SC2059
    printf "$3" >"$C/$1/$2"
}

# ---- run.toml -----------------------------------------------------------------------
GOOD='format_version = 1
[start]
lat = 45.0
lon = -75.0
h = 80.0
heading = 90.0
heading_std = 0.5
static_s = 60.0
[end]
lat = 45.001
lon = -74.99
h = 79.0
t = 1234.5
[imu]
gyro_arw = 0.3
gyro_bias_instability = 5
gyro_bias_tau = 300
accel_vrw = 0.05
accel_bias_instability = 50
accel_bias_tau = 300
[odometer]
scale_std = 0.01
noise_std = 0.02
[agm]
position_std = 0.1
[pipe]
outer_diameter_m = 0.1683
joint_length_m = 12.2
'
MINIMAL='format_version = 1
[start]
lat = -33.5
lon = 151
h = -2
heading = -90
heading_std = 0
static_s = 0
[imu]
gyro_arw = 0.001
gyro_bias_instability = 3600
gyro_bias_tau = 1e6
accel_vrw = 10
accel_bias_instability = 1e5
accel_bias_tau = 1
[odometer]
scale_std = 0.5
noise_std = 1e-3
'
T=run_toml
printf '%s' "$GOOD" >"$C/$T/good.toml"
printf '%s' "$MINIMAL" >"$C/$T/minimal.toml"
printf '%s' "$GOOD" | sed 's/^\[end\]$/[end]  # receiver/; s/^lat = 45.0$/"lat" = 45.0/' >"$C/$T/quoted_key_comment.toml"
printf '%s' "$GOOD" | sed 's/^\[pipe\]$/[pipe]\n# no joint length/; /^joint_length_m/d; /^t = /d' >"$C/$T/no_end_t.toml"
printf 'format_version = 1\nstart = { lat = 1.5, lon = 2.5, h = 0.0, heading = 0.0, heading_std = 1.0, static_s = 5.0 }\nimu = { gyro_arw = 0.1, gyro_bias_instability = 1.0, gyro_bias_tau = 10.0, accel_vrw = 0.1, accel_bias_instability = 1.0, accel_bias_tau = 10.0 }\nodometer = { scale_std = 0.1, noise_std = 0.1 }\n' >"$C/$T/inline_tables.toml"
printf '%s' "$GOOD" | sed 's/format_version = 1/format_version = 2/' >"$C/$T/bad_version.toml"
printf '%s' "$GOOD" | sed 's/gyro_arw = 0.3/gyro_arw = -0.3/' >"$C/$T/bad_negative_spec.toml"
printf '%s' "$GOOD" | sed 's/^lat = 45.0$/lat = 95.0/' >"$C/$T/bad_lat_range.toml"
printf '%s' "$GOOD" | sed 's/^h = 79.0$/h = nan/' >"$C/$T/bad_nan.toml"
printf '%s' "$GOOD" | sed 's/^t = 1234.5$/t = inf/' >"$C/$T/bad_inf.toml"
printf '%s' "$GOOD" | sed '/^accel_vrw/d' >"$C/$T/bad_missing_key.toml"
printf '%s' "$GOOD" | sed 's/^\[pipe\]$/[pipe]\ncolour = "red"/' >"$C/$T/bad_unknown_key.toml"
printf '%s' "$GOOD" | sed 's/^static_s = 60.0$/static_s = 60.0\nstatic_s = 61.0/' >"$C/$T/bad_duplicate_key.toml"
printf '%s' "$GOOD" | sed 's/^heading = 90.0$/heading = "east"/' >"$C/$T/bad_type.toml"
printf '%s' "$GOOD" | sed 's/^\[imu\]$/[imu/' >"$C/$T/bad_syntax.toml"
printf '%s' "$GOOD" | sed 's/^noise_std = 0.02$/noise_std = 0.02 \xff\xfe/' >"$C/$T/bad_not_utf8.toml"
printf '\xef\xbb\xbf%s' "$GOOD" >"$C/$T/bom.toml"
printf '%s' "$GOOD" | sed 's/$/\r/' >"$C/$T/crlf.toml"
: >"$C/$T/bad_empty.toml"

# ---- imu.csv ------------------------------------------------------------------------
T=imu_csv
rates() { # rows of a 100 Hz rates file, from line $1 to $2, skipping sample $3
    for i in $(seq "$1" "$2"); do
        [ "$i" = "${3:-}" ] && continue
        printf '%s,0.001,-0.002,0.0005,0.01,-0.02,-9.80665\n' "$(printf '%d.%02d' $((i / 100)) $((i % 100)))"
    done
}
{ echo 't,gx,gy,gz,ax,ay,az'; rates 0 19; } >"$C/$T/rates.csv"
{ echo 't,gx,gy,gz,ax,ay,az'; rates 0 24 12; } >"$C/$T/rates_gap.csv"
{ echo 't,dthx,dthy,dthz,dvx,dvy,dvz'; for i in 1 2 3 4 5; do echo "0.0$i,1e-5,-2e-5,5e-6,1e-4,-2e-4,-0.0980665"; done; } >"$C/$T/increments.csv"
seed $T comments_blank_crlf.csv '# exported by logger v2\r\n\r\nt,gx,gy,gz,ax,ay,az\r\n# first sample\r\n0, 0 ,0,0,0,0,-9.8\r\n\r\n0.01,-0,0,0,0,0,-9.8\r\n'
seed $T bom_spaces.csv '\xef\xbb\xbf t , gx , gy , gz , ax , ay , az \n1e-3,1E-3,+0.5,.5,5.,-0.0,-9.8\n2e-3,0,0,0,0,0,-9.8\n'
seed $T extreme_floats.csv 't,gx,gy,gz,ax,ay,az\n-1e308,5e-324,-2.2250738585072014e-308,1.7976931348623157e308,0,0,0\n1e308,0.1,0.2,0.30000000000000004,1,2,3\n'
seed $T bad_duplicate_t.csv 't,gx,gy,gz,ax,ay,az\n0,0,0,0,0,0,-9.8\n0,0,0,0,0,0,-9.8\n'
seed $T bad_backwards.csv 't,gx,gy,gz,ax,ay,az\n1,0,0,0,0,0,-9.8\n0.5,0,0,0,0,0,-9.8\n'
seed $T bad_nan.csv 't,gx,gy,gz,ax,ay,az\n0,NaN,0,0,0,0,-9.8\n'
seed $T bad_inf.csv 't,gx,gy,gz,ax,ay,az\n0,0,0,0,1e999,0,-9.8\n'
seed $T bad_text.csv 't,gx,gy,gz,ax,ay,az\n0,0,0,abc,0,0,-9.8\n'
seed $T bad_empty_field.csv 't,gx,gy,gz,ax,ay,az\n0,0,0,0,,0,-9.8\n'
seed $T bad_short_row.csv 't,gx,gy,gz,ax,ay,az\n0,0,0,0,0,-9.8\n'
seed $T bad_long_row.csv 't,gx,gy,gz,ax,ay,az\n0,0,0,0,0,0,-9.8,7\n'
seed $T bad_header.csv 't,gx,gy,gz,ax,ay\n0,0,0,0,0,0\n'
seed $T bad_mixed_header.csv 't,dthx,dthy,dthz,ax,ay,az\n0,0,0,0,0,0,-9.8\n'
seed $T bad_header_only.csv 't,gx,gy,gz,ax,ay,az\n# nothing\n'
seed $T bad_not_utf8.csv 't,gx,gy,gz,ax,ay,az\n0,0,0,0,0,0,-9.8\n0.01,\xff,0,0,0,0,-9.8\n0.02,0,0,0,0,0,-9.8\n'
seed $T no_final_newline.csv 't,gx,gy,gz,ax,ay,az\n0,0,0,0,0,0,-9.8'
: >"$C/$T/bad_empty.csv"

# ---- odometer.csv -------------------------------------------------------------------
T=odometer_csv
seed $T one_wheel.csv 't,d1\n0,0\n0.1,0.05\n0.2,0.1\n'
seed $T two_wheels.csv '# two wheels\nt,d1,d2\n0,0,0\n0.1,0.051,0.049\n\n0.2,-0.0,1e-9\n'
seed $T eight_wheels.csv 't,d1,d2,d3,d4,d5,d6,d7,d8\n0,0,0,0,0,0,0,0,0\n1,1,2,3,4,5,6,7,8\n'
seed $T crlf_bom.csv '\xef\xbb\xbft,d1\r\n0,0\r\n0.5,0.25\r\n'
seed $T bad_nine_wheels.csv 't,d1,d2,d3,d4,d5,d6,d7,d8,d9\n0,0,0,0,0,0,0,0,0,0\n'
seed $T bad_no_wheel.csv 't\n0\n'
seed $T bad_wheel_order.csv 't,d2,d1\n0,0,0\n'
seed $T bad_duplicate_t.csv 't,d1\n0,0\n0,1\n'
seed $T bad_backwards.csv 't,d1\n1,0\n0.9,1\n'
seed $T bad_nan.csv 't,d1,d2\n0,0,nan\n'
seed $T bad_short_row.csv 't,d1,d2\n0,0\n'
seed $T bad_header_only.csv 't,d1\n'
seed $T bad_not_utf8.csv 't,d1\n0,\xc3\x28\n'
: >"$C/$T/bad_empty.csv"

# ---- every small CSV: first byte a..j picks the record type (see csv_records.rs) -----
T=csv_records
# a AgmRecord, b Landmark, c FeatureRecord, d TruthRow, e JunctionTruth, f FeatureTruth,
# g TrajectoryRow, h JunctionRow, i FeatureOut, j TallyRow
seed $T a_agm.csv 'at,id,lat,lon,h\n10.5,AGM-1,45.0001,-75.0002,80.5\n20,AGM 2,-89.9,179.9,-1\n'
seed $T b_landmarks.csv 'bt,id,lat,lon,h\n# surveyed\n0,L1,45,-75,80\n0,L2,45,-75,80\n'
seed $T c_features_clock.csv 'cdistance,id,kind,clock\n12.2,F1,weld,\n30.5,F2,metal loss,3:30\n'
seed $T c_features_no_clock.csv 'cdistance,id,kind\n12.2,F1,dent\n-1,F2,valve\n'
seed $T d_truth.csv 'dt,lat,lon,h,vn,ve,vd,roll,pitch,heading\n0,45,-75,80,0,0,0,0,0,90\n0.1,45.000001,-74.999999,80,1,0.5,-0.01,0.1,-0.2,90.5\n'
seed $T e_junctions_truth.csv 'et_start,t_end,distance_start,distance_end,kind,heading_change,pitch_change\n10,12,5,7,bend,90,0\n20,20,15,15,weld,0,0\n'
seed $T f_features_truth.csv 'fid,kind,clock,distance,s_true,t,lat,lon,h\nF1,weld,,12.2,12.1,30,45,-75,80\nF2,dent,6:00,30,29.8,60,45.1,-75.1,79\n'
seed $T g_trajectory.csv 'gt,distance,lat,lon,h,vn,ve,vd,roll,pitch,heading,std_n,std_e,std_d\n0,0,45,-75,80,0,0,0,0,0,90,0.1,0.1,0.2\n0.1,0.1,45.000001,-75,80,1,0,0,0,0,359.99,0.11,0.11,0.21\n'
seed $T h_junctions.csv 'ht_start,t_end,distance_start,distance_end,heading_change,pitch_change\n10,12,5,7,-45.5,0.25\n'
seed $T i_features_out.csv 'idistance,id,kind,clock,t,lat,lon,h,std_h\n12.2,F1,weld,,30,45,-75,80,0.5\n'
seed $T j_tally.csv 'jjoint,distance,length,lat,lon,h,heading,pitch,curv_h,curv_v,bend,strain_pct\n1,0,12.2,45,-75,80,90,0,0.01,0,0,0.001\n2,12.2,12.1,45.0001,-75,80,91,0.5,1.5,-0.2,1,0.05\n'
seed $T a_bad_lat.csv 'at,id,lat,lon,h\n1,A,91,0,0\n'
seed $T a_bad_lon.csv 'at,id,lat,lon,h\n1,A,0,-180.5,0\n'
seed $T a_bad_empty_id.csv 'at,id,lat,lon,h\n1, ,0,0,0\n'
seed $T b_bad_backwards.csv 'bt,id,lat,lon,h\n2,L1,0,0,0\n1,L2,0,0,0\n'
seed $T c_bad_header.csv 'cdistance,kind,id\n1,a,b\n'
seed $T c_bad_too_many.csv 'cdistance,id,kind,clock\n1,a,b,c,d\n'
seed $T d_bad_nan.csv 'dt,lat,lon,h,vn,ve,vd,roll,pitch,heading\n0,45,-75,80,0,0,0,0,0,NaN\n'
seed $T e_bad_span.csv 'et_start,t_end,distance_start,distance_end,kind,heading_change,pitch_change\n10,9,5,7,bump,0,0\n'
seed $T f_bad_not_utf8.csv 'fid,kind,clock,distance,s_true,t,lat,lon,h\nF\xe9,weld,,1,1,1,0,0,0\n'
seed $T g_bad_short.csv 'gt,distance,lat,lon,h,vn,ve,vd,roll,pitch,heading,std_n,std_e\n0,0,45,-75,80,0,0,0,0,0,90,0.1,0.1\n'
seed $T h_bad_text.csv 'ht_start,t_end,distance_start,distance_end,heading_change,pitch_change\n1,2,3,4,five,6\n'
seed $T i_bad_empty_kind.csv 'idistance,id,kind,clock,t,lat,lon,h,std_h\n12.2,F1,,,30,45,-75,80,0.5\n'
seed $T j_bad_bend.csv 'jjoint,distance,length,lat,lon,h,heading,pitch,curv_h,curv_v,bend,strain_pct\n1,0,12,45,-75,80,90,0,0,0,yes,0\n'
seed $T j_bad_joint.csv 'jjoint,distance,length,lat,lon,h,heading,pitch,curv_h,curv_v,bend,strain_pct\n-1,0,12,45,-75,80,90,0,0,0,0,0\n'
seed $T j_header_only.csv 'jjoint,distance,length,lat,lon,h,heading,pitch,curv_h,curv_v,bend,strain_pct\n'
seed $T a_bad_empty.csv 'a'

# ---- live-ingest UDP frames (binary): written by Python's struct -----------------------
python3 gen_udp_corpus.py
for d in "$C"/*/; do echo "$(basename "$d"): $(find "$d" -type f -regextype posix-extended ! -regex '.*/[0-9a-f]{40}' | wc -l) seeds"; done
