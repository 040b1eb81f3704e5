//! `vop_fuzz::npz_import` under libFuzzer (the same function the stable suite runs on its corpus).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = vop_fuzz::npz_import(data);
});
