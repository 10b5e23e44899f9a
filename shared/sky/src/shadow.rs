//! Precision shadows (model.md section 4).
