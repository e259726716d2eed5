//! stereoservo
pub fn placeholder() {}
