//! Geodesy: EXIF GPS read from the photo's bytes, and WGS84 → ECEF → ENU around the collection's
//! centroid (closed form; tested against published reference points).

/// A geodetic position from EXIF (degrees, metres above the ellipsoid or sea level as the
/// camera wrote it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoPosition {
    /// Latitude, degrees north.
    pub lat_deg: f64,
    /// Longitude, degrees east.
    pub lon_deg: f64,
    /// Altitude, metres (0 when the photo has none).
    pub alt_m: f64,
}

/// WGS84 semi-major axis, metres.
const WGS84_A: f64 = 6_378_137.0;
/// WGS84 flattening.
const WGS84_F: f64 = 1.0 / 298.257_223_563;

/// Earth-centred, earth-fixed coordinates (metres) of a WGS84 position.
pub fn wgs84_to_ecef(p: &GeoPosition) -> [f64; 3] {
    let e2 = WGS84_F * (2.0 - WGS84_F);
    let (lat, lon) = (p.lat_deg.to_radians(), p.lon_deg.to_radians());
    let n = WGS84_A / (1.0 - e2 * lat.sin().powi(2)).sqrt();
    [
        (n + p.alt_m) * lat.cos() * lon.cos(),
        (n + p.alt_m) * lat.cos() * lon.sin(),
        (n * (1.0 - e2) + p.alt_m) * lat.sin(),
    ]
}

/// East-north-up coordinates (metres) of `ecef` in the tangent frame at `origin`.
pub fn ecef_to_enu(ecef: [f64; 3], origin: &GeoPosition) -> [f64; 3] {
    let o = wgs84_to_ecef(origin);
    let d = [ecef[0] - o[0], ecef[1] - o[1], ecef[2] - o[2]];
    let (lat, lon) = (origin.lat_deg.to_radians(), origin.lon_deg.to_radians());
    let (sl, cl, so, co) = (lat.sin(), lat.cos(), lon.sin(), lon.cos());
    [
        -so * d[0] + co * d[1],
        -sl * co * d[0] - sl * so * d[1] + cl * d[2],
        cl * co * d[0] + cl * so * d[1] + sl * d[2],
    ]
}

/// EXIF GPS of a JPEG's bytes, when it has latitude and longitude (altitude optional).
pub fn exif_gps(bytes: &[u8]) -> Option<GeoPosition> {
    let exif = vop_io::image_io::read_exif(bytes)?;
    let get = |t| exif.get_field(t, exif::In::PRIMARY);
    let dms = |t| -> Option<f64> {
        match &get(t)?.value {
            exif::Value::Rational(v) if v.len() >= 3 => {
                let f = |r: &exif::Rational| r.to_f64();
                Some(f(&v[0]) + f(&v[1]) / 60.0 + f(&v[2]) / 3600.0)
            }
            _ => None,
        }
    };
    let reference = |t| -> Option<u8> {
        match &get(t)?.value {
            exif::Value::Ascii(v) => v.first().and_then(|s| s.first()).copied(),
            _ => None,
        }
    };
    let mut lat = dms(exif::Tag::GPSLatitude)?;
    let mut lon = dms(exif::Tag::GPSLongitude)?;
    if reference(exif::Tag::GPSLatitudeRef) == Some(b'S') {
        lat = -lat;
    }
    if reference(exif::Tag::GPSLongitudeRef) == Some(b'W') {
        lon = -lon;
    }
    let mut alt = match get(exif::Tag::GPSAltitude).map(|f| &f.value) {
        Some(exif::Value::Rational(v)) if !v.is_empty() => v[0].to_f64(),
        _ => 0.0,
    };
    if let Some(exif::Value::Byte(v)) = get(exif::Tag::GPSAltitudeRef).map(|f| &f.value) {
        if v.first() == Some(&1) {
            alt = -alt; // below sea level
        }
    }
    let ok = lat.is_finite() && lon.is_finite() && lat.abs() <= 90.0 && lon.abs() <= 180.0;
    (ok && alt.is_finite()).then_some(GeoPosition {
        lat_deg: lat,
        lon_deg: lon,
        alt_m: alt,
    })
}

/// ENU positions (metres) around the centroid of the photos that have a position; `None` stays
/// `None`.
pub fn local_frame(positions: &[Option<GeoPosition>]) -> Vec<Option<[f64; 3]>> {
    let have: Vec<&GeoPosition> = positions.iter().flatten().collect();
    if have.is_empty() {
        return vec![None; positions.len()];
    }
    let n = have.len() as f64;
    let origin = GeoPosition {
        lat_deg: have.iter().map(|p| p.lat_deg).sum::<f64>() / n,
        lon_deg: have.iter().map(|p| p.lon_deg).sum::<f64>() / n,
        alt_m: have.iter().map(|p| p.alt_m).sum::<f64>() / n,
    };
    positions
        .iter()
        .map(|p| p.map(|p| ecef_to_enu(wgs84_to_ecef(&p), &origin)))
        .collect()
}
