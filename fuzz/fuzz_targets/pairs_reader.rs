//! The candidates / pairs reader and the geometry (replay) file reader on arbitrary text.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(list) = vop_score::candidates::CandidateList::parse(text, "fuzz.txt") {
        for c in &list.pairs {
            assert!(c.query < list.names.len() && c.db < list.names.len());
        }
        if let Ok(records) = vop_graph::geometry_file::parse(text, "fuzz.txt", &list.names) {
            for &(a, b) in records.keys() {
                assert!(a <= b && b < list.names.len());
            }
        }
    }
    let names: Vec<String> = ["a.jpg", "b.jpg", "c.jpg"].map(String::from).to_vec();
    let _ = vop_graph::geometry_file::parse(text, "fuzz.txt", &names);
});
