//! `vop_fuzz::pairs_reader` under libFuzzer (the same function the stable suite runs on its corpus).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = vop_fuzz::pairs_reader(data);
});
