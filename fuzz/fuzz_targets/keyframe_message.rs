#![no_main]
//! `loopd::fuzz::keyframe_message` under libFuzzer.
libfuzzer_sys::fuzz_target!(|data: &[u8]| loopd::fuzz::keyframe_message(data));
