//! The index reader on arbitrary bytes. Half of the inputs get a valid BLAKE3 trailer appended,
//! so the fuzzer reaches the header and section checks behind the checksum.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("fuzz.vopi");
    let _ = vop_score::index::validate(path, data);
    let mut fixed = data.to_vec();
    fixed.extend_from_slice(blake3::hash(data).as_bytes());
    if let Ok(layout) = vop_score::index::validate(path, &fixed) {
        // Whatever validated must be addressable.
        assert!(layout.patches.end <= fixed.len() && layout.globals.end <= fixed.len());
        assert!(layout.sparse.end <= fixed.len());
    }
});
