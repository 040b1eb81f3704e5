//! Finding and decoding images. Discovery is recursive and deterministic, in content order (see
//! [`content_key`]) so that nothing downstream depends on what the photos are called; decoding
//! is bounded in memory, applies EXIF orientation first, and turns every failure into a
//! [`IoError::Image`] that names the file, so callers can report it and carry on.

use crate::error::{IoError, Result};
use image::{ImageDecoder, ImageReader, RgbImage};
use std::collections::HashSet;
use std::path::{Path, PathBuf};

/// Extensions that count as images (compared case-insensitively).
pub const IMAGE_EXTENSIONS: &[&str] = &["jpg", "jpeg", "png"];

/// Largest decoded allocation in bytes (a 20 000 × 20 000 RGB photo needs 1.2 GB and is refused).
pub const DEFAULT_MAX_ALLOC_BYTES: u64 = 512 * 1024 * 1024;

/// One image found under the image root.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImageEntry {
    /// Path relative to the root with `/` separators, as COLMAP and hloc name images.
    pub name: String,
    /// Full path on disk.
    pub path: PathBuf,
    /// [`content_key`] of the file: what orders the images, in place of the name.
    pub content: [u8; 16],
}

/// Result of scanning a folder: the images, and what was passed over with the reason.
#[derive(Debug, Default)]
pub struct Discovery {
    /// Images in content order: by [`content_key`], then by name (equal keys: the same bytes).
    pub images: Vec<ImageEntry>,
    /// Paths that look like images but cannot be used, with a one-line reason.
    pub skipped: Vec<(PathBuf, String)>,
}

/// Options of [`discover_images`].
#[derive(Debug, Clone, Copy, Default)]
pub struct DiscoverOptions {
    /// Refuse names that differ only in case (they collide on case-insensitive file systems).
    pub reject_case_duplicates: bool,
    /// List in name order and read no file: for callers that key the photos by something else
    /// (COLMAP's features) or only look names up (imported embeddings). Keys stay zero.
    pub name_order: bool,
}

fn has_image_extension(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.iter().any(|x| e.eq_ignore_ascii_case(x)))
}

/// Recursively lists the images under `root`, in content order. Symlinked folders are followed
/// once (loops are cut); names that are not UTF-8 are skipped with a reason, because COLMAP stores
/// names as text. Case duplicates are resolved by name (the first spelling is kept).
pub fn discover_images(root: &Path, opts: DiscoverOptions) -> Result<Discovery> {
    let meta = std::fs::metadata(root).map_err(|e| IoError::read(root, e))?;
    if !meta.is_dir() {
        return Err(IoError::read(
            root,
            std::io::Error::other("not a directory"),
        ));
    }
    let mut out = Discovery::default();
    let mut seen_dirs = HashSet::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let canon = std::fs::canonicalize(&dir).unwrap_or_else(|_| dir.clone());
        if !seen_dirs.insert(canon) {
            out.skipped.push((
                dir.clone(),
                "directory already visited (symlink loop)".into(),
            ));
            continue;
        }
        let entries = match std::fs::read_dir(&dir) {
            Ok(e) => e,
            Err(e) => {
                out.skipped.push((dir.clone(), format!("cannot list: {e}")));
                continue;
            }
        };
        for entry in entries.flatten() {
            let path = entry.path();
            let meta = match std::fs::metadata(&path) {
                Ok(m) => m,
                Err(e) => {
                    if has_image_extension(&path) {
                        out.skipped.push((path, format!("cannot stat: {e}")));
                    }
                    continue;
                }
            };
            if meta.is_dir() {
                stack.push(path);
                continue;
            }
            if !has_image_extension(&path) {
                continue;
            }
            let rel = path.strip_prefix(root).unwrap_or(&path);
            let mut parts = Vec::new();
            let mut utf8 = true;
            for c in rel.components() {
                match c.as_os_str().to_str() {
                    Some(s) => parts.push(s.to_string()),
                    None => utf8 = false,
                }
            }
            if !utf8 {
                out.skipped
                    .push((path, "file name is not valid UTF-8; rename it".into()));
                continue;
            }
            let name = parts.join("/");
            // A name that pairs files cannot express is a bad file like any other: skipped
            // with its reason, not the end of the run.
            if let Err(e) = crate::names::check_name(&name) {
                out.skipped.push((path, e.to_string()));
                continue;
            }
            out.images.push(ImageEntry {
                name,
                path,
                content: [0; 16],
            });
        }
    }
    out.images.sort_by(|a, b| a.name.cmp(&b.name));
    out.skipped.sort();
    if opts.reject_case_duplicates {
        let mut seen = std::collections::HashMap::new();
        let mut keep = Vec::with_capacity(out.images.len());
        for img in std::mem::take(&mut out.images) {
            let key = img.name.to_lowercase();
            if let Some(first) = seen.get(&key) {
                out.skipped.push((
                    img.path.clone(),
                    format!("name differs from {first} only in case"),
                ));
            } else {
                seen.insert(key, img.name.clone());
                keep.push(img);
            }
        }
        out.images = keep;
    }
    // Every later choice that an order decides (the builder's shuffle, vocabulary samples, ties,
    // shards, COLMAP image ids in `--database`) then follows the photos, not their names.
    if !opts.name_order {
        for e in &mut out.images {
            e.content = content_key(&e.path);
        }
        out.images
            .sort_by(|x, y| x.content.cmp(&y.content).then_with(|| x.name.cmp(&y.name)));
    }
    Ok(out)
}

/// Bytes hashed at each end of a file by [`content_key`].
const CONTENT_KEY_SPAN: u64 = 64 * 1024;

/// A key of a file's content, independent of its name and folder: the first 16 bytes of BLAKE3
/// of its length, its first and its last [`CONTENT_KEY_SPAN`] bytes (the ends of a JPEG or PNG
/// hold entropy-coded pixels, so distinct photos differ there; reading whole files would double
/// discovery's I/O). A file that cannot be read gets the zero key; its decoder reports it later,
/// naming it.
pub fn content_key(path: &Path) -> [u8; 16] {
    use std::io::{Read, Seek, SeekFrom};
    let read = || -> std::io::Result<[u8; 16]> {
        let mut f = std::fs::File::open(path)?;
        let len = f.metadata()?.len();
        let mut h = blake3::Hasher::new();
        h.update(&len.to_le_bytes());
        let mut buf = Vec::with_capacity(CONTENT_KEY_SPAN as usize);
        (&mut f).take(CONTENT_KEY_SPAN).read_to_end(&mut buf)?;
        h.update(&buf);
        if len > CONTENT_KEY_SPAN {
            f.seek(SeekFrom::Start(
                len.saturating_sub(CONTENT_KEY_SPAN).max(CONTENT_KEY_SPAN),
            ))?;
            buf.clear();
            f.take(CONTENT_KEY_SPAN).read_to_end(&mut buf)?;
            h.update(&buf);
        }
        let mut key = [0; 16];
        key.copy_from_slice(&h.finalize().as_bytes()[..16]);
        Ok(key)
    };
    read().unwrap_or([0; 16])
}

/// A content key as the index stores it: 32 lowercase hex digits, which sort as the bytes do.
pub fn content_hex(key: &[u8; 16]) -> String {
    use std::fmt::Write;
    key.iter().fold(String::with_capacity(32), |mut s, b| {
        let _ = write!(s, "{b:02x}");
        s
    })
}

/// A decoded image, upright, in 8-bit RGB.
#[derive(Debug, Clone)]
pub struct LoadedImage {
    /// Pixels after EXIF orientation.
    pub rgb: RgbImage,
    /// Focal length in pixels from EXIF `FocalLengthIn35mmFilm`, when present.
    pub focal_px: Option<f64>,
}

/// Decodes `path` to upright RGB8 within `max_alloc_bytes`. Grayscale, 16-bit and CMYK inputs are
/// converted; empty, truncated, corrupt or oversized files give an error naming the file.
pub fn load_image(path: &Path, max_alloc_bytes: u64) -> Result<LoadedImage> {
    let bytes = std::fs::read(path).map_err(|e| IoError::read(path, e))?;
    decode_image(path, &bytes, max_alloc_bytes)
}

/// Like [`load_image`] on bytes already in memory; `path` only names the file in errors.
pub fn decode_image(path: &Path, bytes: &[u8], max_alloc_bytes: u64) -> Result<LoadedImage> {
    if bytes.is_empty() {
        return Err(IoError::image(path, "file is empty"));
    }
    if bytes.starts_with(&[0xFF, 0xD8]) && !has_jpeg_end(bytes) {
        // Decoders fill a truncated JPEG with grey; embedding that would silently poison retrieval.
        return Err(IoError::image(
            path,
            "truncated JPEG (no end-of-image marker)",
        ));
    }
    let mut reader = ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| IoError::image(path, e.to_string()))?;
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(max_alloc_bytes);
    reader.limits(limits);
    let mut decoder = reader
        .into_decoder()
        .map_err(|e| IoError::image(path, e.to_string()))?;
    let (w, h) = decoder.dimensions();
    if w == 0 || h == 0 {
        return Err(IoError::image(path, "image has zero size"));
    }
    if u64::from(w) * u64::from(h) * 3 > max_alloc_bytes {
        return Err(IoError::image(
            path,
            format!("{w}x{h} px exceeds the decode memory limit of {max_alloc_bytes} bytes"),
        ));
    }
    let orientation = decoder
        .orientation()
        .unwrap_or(image::metadata::Orientation::NoTransforms);
    let mut img = image::DynamicImage::from_decoder(decoder)
        .map_err(|e| IoError::image(path, e.to_string()))?;
    img.apply_orientation(orientation);
    let rgb = img.into_rgb8();
    let focal_px = exif_focal_px(bytes, rgb.width().max(rgb.height()));
    Ok(LoadedImage { rgb, focal_px })
}

/// True when a JPEG's end-of-image marker (FF D9) lies in its last kilobyte (trailing padding is
/// common; an EXIF thumbnail's own marker sits near the start and does not count).
fn has_jpeg_end(bytes: &[u8]) -> bool {
    let tail = &bytes[bytes.len().saturating_sub(1024)..];
    tail.windows(2).any(|w| w == [0xFF, 0xD9])
}

/// Focal length in pixels from the 35 mm-equivalent EXIF tag: f_px = f35 / 36 mm × long side.
fn exif_focal_px(bytes: &[u8], long_side: u32) -> Option<f64> {
    let exif = read_exif(bytes)?;
    let field = exif.get_field(exif::Tag::FocalLengthIn35mmFilm, exif::In::PRIMARY)?;
    let f35 = field.value.get_uint(0)?;
    (f35 > 0).then(|| f64::from(f35) / 36.0 * f64::from(long_side))
}

/// The EXIF block of a JPEG. Rewritten blocks can be laid out in ways the strict container reader
/// rejects (seen here: one re-serialised with its `Exif\0\0` header twice); the focal length decides
/// between the 5-point E and the 7-point F for every pair of the photo, so a photo must not lose
/// it because of how its bytes are laid out. Falls back to the first TIFF header that parses after
/// an `Exif\0\0` marker in the first 64 KiB.
pub fn read_exif(bytes: &[u8]) -> Option<exif::Exif> {
    let reader = exif::Reader::new();
    if let Ok(e) = reader.read_from_container(&mut std::io::Cursor::new(bytes)) {
        return Some(e);
    }
    let head = &bytes[..bytes.len().min(64 * 1024)];
    let marker = b"Exif\0\0";
    (0..head.len().saturating_sub(marker.len()))
        .filter(|&i| &head[i..i + marker.len()] == marker)
        .find_map(|i| reader.read_raw(bytes[i + marker.len()..].to_vec()).ok())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_and_garbage_are_errors_naming_the_file() {
        let p = Path::new("dir/bad.jpg");
        let e = decode_image(p, b"", DEFAULT_MAX_ALLOC_BYTES).unwrap_err();
        assert!(e.to_string().contains("dir/bad.jpg"), "{e}");
        let e = decode_image(p, b"\xff\xd8\xff\xe0garbage", DEFAULT_MAX_ALLOC_BYTES).unwrap_err();
        assert!(e.to_string().contains("bad.jpg"), "{e}");
    }

    #[test]
    fn focal_survives_an_exif_block_rewritten_with_a_doubled_header() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/lund_forward/s00.jpg");
        let bytes = std::fs::read(&path).unwrap();
        let want = exif_focal_px(&bytes, 1024).expect("fixture has a 35 mm focal length");
        // APP1 segment: FF E1, length, "Exif\0\0", TIFF. Insert a second "Exif\0\0".
        let at = bytes.windows(6).position(|w| w == b"Exif\0\0").unwrap();
        let mut odd = bytes[..at + 6].to_vec();
        odd.extend_from_slice(b"Exif\0\0");
        odd.extend_from_slice(&bytes[at + 6..]);
        let len = u16::from_be_bytes([odd[at - 2], odd[at - 1]]) + 6;
        odd[at - 2..at].copy_from_slice(&len.to_be_bytes());
        assert!(exif::Reader::new()
            .read_from_container(&mut std::io::Cursor::new(&odd))
            .is_err());
        assert_eq!(exif_focal_px(&odd, 1024), Some(want));
        // Same pixels.
        let a = decode_image(&path, &bytes, DEFAULT_MAX_ALLOC_BYTES).unwrap();
        let b = decode_image(&path, &odd, DEFAULT_MAX_ALLOC_BYTES).unwrap();
        assert_eq!(a.rgb, b.rgb);
        assert_eq!(a.focal_px, b.focal_px);
    }

    #[test]
    fn png_roundtrip_and_grayscale() {
        let mut buf = Vec::new();
        let g = image::GrayImage::from_fn(5, 3, |x, _| image::Luma([x as u8 * 40]));
        image::DynamicImage::ImageLuma8(g)
            .write_to(&mut std::io::Cursor::new(&mut buf), image::ImageFormat::Png)
            .unwrap();
        let img = decode_image(Path::new("g.png"), &buf, DEFAULT_MAX_ALLOC_BYTES).unwrap();
        assert_eq!(img.rgb.dimensions(), (5, 3));
        assert_eq!(img.rgb.get_pixel(2, 1).0, [80, 80, 80]);
    }

    #[test]
    fn discovery_is_recursive_sorted_and_case_insensitive() {
        let d = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(d.path().join("sub/deeper")).unwrap();
        std::fs::create_dir_all(d.path().join("fake.jpg")).unwrap();
        for f in [
            "b.JPG",
            "a.png",
            "sub/c.jpeg",
            "sub/deeper/d.Jpg",
            "notes.txt",
        ] {
            std::fs::write(d.path().join(f), b"x").unwrap();
        }
        let found = discover_images(d.path(), DiscoverOptions::default()).unwrap();
        let names: Vec<_> = found.images.iter().map(|i| i.name.as_str()).collect();
        assert_eq!(names, ["a.png", "b.JPG", "sub/c.jpeg", "sub/deeper/d.Jpg"]);
    }

    #[test]
    fn the_order_follows_the_contents_not_the_names_or_folders() {
        // Three photos, large enough that both ends of the content key are read.
        let contents: Vec<Vec<u8>> = (0..3u8)
            .map(|i| (0..200_000u32).map(|k| (k % 251) as u8 ^ i).collect())
            .collect();
        let order_under = |names: [&str; 3]| {
            let d = tempfile::tempdir().unwrap();
            for (name, bytes) in names.iter().zip(&contents) {
                let p = d.path().join(name);
                std::fs::create_dir_all(p.parent().unwrap()).unwrap();
                std::fs::write(p, bytes).unwrap();
            }
            let found = discover_images(d.path(), DiscoverOptions::default()).unwrap();
            found
                .images
                .iter()
                .map(|e| std::fs::read(&e.path).unwrap())
                .collect::<Vec<_>>()
        };
        let a = order_under(["a.jpg", "b.jpg", "c.jpg"]);
        assert_eq!(a, order_under(["z.jpg", "y.jpg", "x.jpg"]));
        assert_eq!(a, order_under(["d1/m.jpg", "d0/q.jpg", "n.png"]));
        // Asked for name order, discovery reads no file and lists by name.
        let d = tempfile::tempdir().unwrap();
        for (name, bytes) in ["b.jpg", "a.jpg", "c.jpg"].iter().zip(&contents) {
            std::fs::write(d.path().join(name), bytes).unwrap();
        }
        let by_name = DiscoverOptions {
            name_order: true,
            ..Default::default()
        };
        let found = discover_images(d.path(), by_name).unwrap();
        let names: Vec<_> = found.images.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["a.jpg", "b.jpg", "c.jpg"]);
        assert!(found.images.iter().all(|e| e.content == [0; 16]));
        // Only the middle byte differs: still distinct keys, so the order is by key, not name.
        let mut mid = contents[0].clone();
        mid[100_000] ^= 1;
        assert_eq!(content_key_of(&contents[0]), content_key_of(&contents[0]));
        assert_ne!(content_key_of(&contents[0]), content_key_of(&contents[1]));
        // The middle is not read (the ends are): such twins tie and keep the name order.
        assert_eq!(content_key_of(&contents[0]), content_key_of(&mid));
    }

    fn content_key_of(bytes: &[u8]) -> [u8; 16] {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("f.jpg");
        std::fs::write(&p, bytes).unwrap();
        content_key(&p)
    }

    #[test]
    fn a_name_pairs_files_cannot_express_is_skipped_not_fatal() {
        let d = tempfile::tempdir().unwrap();
        for f in ["ok.jpg", "with space.jpg", "#hash.jpg"] {
            std::fs::write(d.path().join(f), b"x").unwrap();
        }
        let found = discover_images(d.path(), DiscoverOptions::default()).unwrap();
        let names: Vec<_> = found.images.iter().map(|i| i.name.as_str()).collect();
        assert_eq!(names, ["ok.jpg"]);
        assert_eq!(found.skipped.len(), 2);
        assert!(found.skipped.iter().all(|(_, why)| why.contains("rename")));
    }

    fn png_bytes(img: &image::DynamicImage) -> Vec<u8> {
        let mut buf = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut buf), image::ImageFormat::Png)
            .unwrap();
        buf
    }

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../fixtures/odd")
            .join(name)
    }

    #[test]
    fn sixteen_bit_and_one_pixel_pngs_decode() {
        let g = image::ImageBuffer::<image::Rgb<u16>, _>::from_fn(4, 2, |x, _| {
            image::Rgb([x as u16 * 16384, 65535, 0])
        });
        let img = decode_image(
            Path::new("deep.png"),
            &png_bytes(&image::DynamicImage::ImageRgb16(g)),
            DEFAULT_MAX_ALLOC_BYTES,
        )
        .unwrap();
        assert_eq!(img.rgb.get_pixel(2, 0).0, [128, 255, 0]);
        let one = image::RgbImage::from_pixel(1, 1, image::Rgb([9, 8, 7]));
        let img = decode_image(
            Path::new("dot.png"),
            &png_bytes(&image::DynamicImage::ImageRgb8(one)),
            DEFAULT_MAX_ALLOC_BYTES,
        )
        .unwrap();
        assert_eq!(img.rgb.dimensions(), (1, 1));
    }

    #[test]
    fn cmyk_jpeg_decodes_to_rgb_and_exif_rotation_is_applied() {
        let img = load_image(&fixture("cmyk.jpg"), DEFAULT_MAX_ALLOC_BYTES).unwrap();
        assert_eq!(img.rgb.dimensions(), (320, 214));
        // Not inverted: the fountain photo is mostly mid-grey stone, not its CMYK complement.
        let mean: f64 = img.rgb.as_raw().iter().map(|&v| f64::from(v)).sum::<f64>()
            / img.rgb.as_raw().len() as f64;
        let plain = load_image(&fixture("exif_rot6.jpg"), DEFAULT_MAX_ALLOC_BYTES).unwrap();
        let plain_mean: f64 = plain
            .rgb
            .as_raw()
            .iter()
            .map(|&v| f64::from(v))
            .sum::<f64>()
            / plain.rgb.as_raw().len() as f64;
        assert!(
            (mean - plain_mean).abs() < 20.0,
            "CMYK mean {mean} vs RGB {plain_mean}"
        );
        // Stored 320 × 214 with Orientation = 6 (rotate 90° clockwise to display).
        assert_eq!(plain.rgb.dimensions(), (214, 320));
    }

    #[test]
    fn bad_crc_png_and_huge_header_are_refused_with_the_file_name() {
        let good = png_bytes(&image::DynamicImage::ImageRgb8(image::RgbImage::from_fn(
            64,
            64,
            |x, y| image::Rgb([x as u8, y as u8, 3]),
        )));
        // Flip one byte inside the IDAT payload: the chunk CRC no longer matches.
        let idat = good.windows(4).position(|w| w == b"IDAT").unwrap();
        let mut bad = good.clone();
        bad[idat + 8] ^= 0x55;
        let e = decode_image(Path::new("crc.png"), &bad, DEFAULT_MAX_ALLOC_BYTES).unwrap_err();
        assert!(e.to_string().contains("crc.png"), "{e}");
        // A 20 000 × 20 000 header: refused before any pixel buffer is allocated.
        let mut huge = good[..idat - 4].to_vec();
        let ihdr = huge.windows(4).position(|w| w == b"IHDR").unwrap();
        huge[ihdr + 4..ihdr + 8].copy_from_slice(&20_000u32.to_be_bytes());
        huge[ihdr + 8..ihdr + 12].copy_from_slice(&20_000u32.to_be_bytes());
        let crc = crc32(&huge[ihdr..ihdr + 17]);
        huge[ihdr + 17..ihdr + 21].copy_from_slice(&crc.to_be_bytes());
        huge.extend_from_slice(&good[idat - 4..]);
        let e = decode_image(Path::new("huge.png"), &huge, DEFAULT_MAX_ALLOC_BYTES).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("huge.png") && msg.contains("20000x20000"),
            "{msg}"
        );
    }

    /// CRC-32 (PNG chunk checksum), bitwise: only the test needs it.
    fn crc32(bytes: &[u8]) -> u32 {
        let mut c = 0xFFFF_FFFFu32;
        for &b in bytes {
            c ^= u32::from(b);
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }

    #[test]
    fn non_utf8_names_symlink_loops_and_case_duplicates_are_reported() {
        use std::os::unix::ffi::OsStrExt;
        let d = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(d.path().join("sub")).unwrap();
        std::fs::write(d.path().join("A.jpg"), b"x").unwrap();
        std::fs::write(d.path().join("a.JPG"), b"x").unwrap();
        std::fs::write(d.path().join("sub/ok.png"), b"x").unwrap();
        let bad = std::ffi::OsStr::from_bytes(b"caf\xe9.jpg");
        std::fs::write(d.path().join(bad), b"x").unwrap();
        // sub/loop -> .. : following it once more would recurse forever.
        std::os::unix::fs::symlink("..", d.path().join("sub/loop")).unwrap();
        let found = discover_images(
            d.path(),
            DiscoverOptions {
                reject_case_duplicates: true,
                ..Default::default()
            },
        )
        .unwrap();
        let names: Vec<_> = found.images.iter().map(|i| i.name.as_str()).collect();
        assert_eq!(names, ["A.jpg", "sub/ok.png"]);
        let reasons: Vec<String> = found
            .skipped
            .iter()
            .map(|(p, r)| format!("{}: {r}", p.display()))
            .collect();
        let has = |needle: &str| reasons.iter().any(|r| r.contains(needle));
        assert!(has("not valid UTF-8"), "{reasons:?}");
        assert!(
            has("a.JPG: name differs from A.jpg only in case"),
            "{reasons:?}"
        );
        assert!(has("symlink loop"), "{reasons:?}");
        // Without the option both spellings are kept.
        let all = discover_images(d.path(), DiscoverOptions::default()).unwrap();
        assert_eq!(all.images.len(), 3);
    }
}
