#![no_main]
//! `loopd::fuzz::http_json` under libFuzzer.
libfuzzer_sys::fuzz_target!(|data: &[u8]| loopd::fuzz::http_json(data));
