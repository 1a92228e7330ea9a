#![no_main]
//! `loopd::fuzz::bearer` under libFuzzer.
libfuzzer_sys::fuzz_target!(|data: &[u8]| loopd::fuzz::bearer(data));
