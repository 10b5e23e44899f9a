//! Element sets from text: TLE (two-line or three-line, with names) and OMM (CCSDS 502.0) in
//! JSON, checked line by line so that an error names the line, the column and, for a bad
//! checksum, both sums.

use thiserror::Error;

/// What went wrong reading, propagating or searching a real orbit.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum OrbitError {
    /// A TLE line that is not well formed.
    #[error("TLE line {line}, column {column}: {what}")]
    Tle {
        /// The line in the text, from 1.
        line: usize,
        /// The column in that line, from 1.
        column: usize,
        /// What is wrong there.
        what: String,
    },
    /// An OMM that does not parse.
    #[error("OMM: {message}")]
    Omm {
        /// The JSON parser's message, with line and column.
        message: String,
    },
    /// Text that holds no element set.
    #[error("no element set found (expected TLEs, two or three lines each, or OMM JSON)")]
    Empty,
    /// An element set SGP4 cannot start from.
    #[error("{satellite}: SGP4 cannot use these elements: {message}")]
    Elements {
        /// The satellite.
        satellite: String,
        /// Why.
        message: String,
    },
    /// A propagation that fails at an epoch (decay, eccentricity out of range).
    #[error("{satellite}: SGP4 fails {minutes:.1} min after the element epoch: {message}")]
    Propagation {
        /// The satellite.
        satellite: String,
        /// Minutes since the element set's epoch.
        minutes: f64,
        /// Why.
        message: String,
    },
    /// An epoch that does not parse.
    #[error(
        "epoch {text:?} does not parse (expected UTC as 2026-12-25T12:00:00Z, \
         2026-12-25 12:00:00 or 2026-12-25)"
    )]
    BadEpoch {
        /// The text given.
        text: String,
    },
    /// An Earth-orientation file line that does not parse.
    #[error("EOP line {line}: {what}")]
    Eop {
        /// The line, from 1.
        line: usize,
        /// What is wrong.
        what: String,
    },
    /// A station that is neither a catalogue city nor `LAT,LON[,H]`.
    #[error(
        "station {text:?} is neither a catalogue city ({known}) nor LAT,LON[,H] (geodetic \
         degrees, metres above the WGS84 ellipsoid)",
        known = crate::catalogue::names().join(", ")
    )]
    BadStation {
        /// The text given.
        text: String,
    },
    /// A station, window or search parameter out of range.
    #[error("{field} = {value} is out of range ({allowed})")]
    OutOfRange {
        /// The parameter.
        field: &'static str,
        /// Its value.
        value: f64,
        /// The allowed range, in words.
        allowed: &'static str,
    },
}

/// The TLE checksum of a line's first 68 columns: the sum of its digits, plus one for each
/// minus sign, modulo 10 (Space-Track's TLE format description).
fn checksum(line: &[u8]) -> u32 {
    line.iter()
        .take(68)
        .map(|&c| match c {
            b'0'..=b'9' => u32::from(c - b'0'),
            b'-' => 1,
            _ => 0,
        })
        .sum::<u32>()
        % 10
}

/// Checks one TLE line (`number` 1 or 2) at text line `at`: its length, its line number and
/// its checksum.
fn check_line(text: &str, number: u8, at: usize) -> Result<(), OrbitError> {
    let err = |column, what: String| OrbitError::Tle {
        line: at,
        column,
        what,
    };
    let b = text.as_bytes();
    if b.first() != Some(&(b'0' + number)) {
        return Err(err(
            1,
            format!("expected line {number} of a TLE to start with '{number}'"),
        ));
    }
    if b.len() != 69 {
        return Err(err(
            b.len().min(69) + 1,
            format!("a TLE line has 69 columns, this one {}", b.len()),
        ));
    }
    let stored = b[68];
    if !stored.is_ascii_digit() {
        return Err(err(
            69,
            format!("the checksum {:?} is not a digit", stored as char),
        ));
    }
    let computed = checksum(b);
    if u32::from(stored - b'0') != computed {
        return Err(err(
            69,
            format!(
                "bad checksum: the line says {}, its columns 1-68 sum to {computed} (mod 10)",
                stored as char
            ),
        ));
    }
    Ok(())
}

/// The OMM messages of a CCSDS 502.0 XML document (an `<ndm>` of `<omm>`s, or one `<omm>`,
/// as Celestrak's `FORMAT=xml` and Space-Track write them): each `<omm>`'s leaf elements
/// (`OBJECT_NAME`, `EPOCH`, `MEAN_MOTION`, ... wherever they sit in its header, metadata and
/// data) become the fields of one OMM, read as OMM JSON is.
fn parse_omm_xml(text: &str) -> Result<Vec<sgp4::Elements>, OrbitError> {
    use quick_xml::events::Event;
    use serde_json::{Map, Value};
    // Text and entities of the current leaf, appended to its field.
    fn append(fields: &mut Option<Map<String, Value>>, tag: &str, piece: &str) {
        if let Some(f) = fields.as_mut() {
            match f
                .entry(tag.to_string())
                .or_insert_with(|| Value::String(String::new()))
            {
                Value::String(s) => s.push_str(piece),
                other => *other = Value::String(piece.to_string()),
            }
        }
    }
    let line_of = |pos: u64| {
        text[..(pos as usize).min(text.len())]
            .lines()
            .count()
            .max(1)
    };
    let mut reader = quick_xml::Reader::from_str(text);
    reader.config_mut().trim_text(true);
    let mut out = Vec::new();
    let mut fields: Option<serde_json::Map<String, serde_json::Value>> = None;
    let mut tag = String::new();
    let bad = |pos: u64, what: String| OrbitError::Omm {
        message: format!("XML line {}: {what}", line_of(pos)),
    };
    loop {
        let pos = reader.buffer_position();
        match reader.read_event() {
            Err(e) => {
                let detail = std::error::Error::source(&e)
                    .map(|c| format!(": {c}"))
                    .unwrap_or_default();
                return Err(bad(reader.error_position(), format!("{e}{detail}")));
            }
            Ok(Event::Eof) => break,
            Ok(Event::Start(e)) => {
                tag = e.local_name().as_ref().to_string();
                if tag == "omm" {
                    fields = Some(serde_json::Map::new());
                }
            }
            Ok(Event::Text(t)) => append(&mut fields, &tag, &t.into_inner()),
            // The five predefined entities and character references, in a name (`&amp;`).
            Ok(Event::GeneralRef(r)) => {
                let ch = match r.as_ref() {
                    "amp" => Some('&'),
                    "lt" => Some('<'),
                    "gt" => Some('>'),
                    "quot" => Some('"'),
                    "apos" => Some('\''),
                    _ => r.resolve_char_ref().map_err(|e| bad(pos, e.to_string()))?,
                };
                let Some(ch) = ch else {
                    return Err(bad(pos, format!("unknown entity &{};", r.as_ref())));
                };
                append(&mut fields, &tag, ch.encode_utf8(&mut [0; 4]));
            }
            Ok(Event::End(e)) => {
                if e.local_name().as_ref() == "omm" {
                    let mut f = fields.take().unwrap_or_default();
                    for v in f.values_mut() {
                        if let serde_json::Value::String(t) = v {
                            *t = t.trim().to_string();
                        }
                    }
                    let name = f
                        .get("OBJECT_NAME")
                        .and_then(|v| v.as_str())
                        .unwrap_or("?")
                        .to_string();
                    let e: sgp4::Elements = serde_json::from_value(serde_json::Value::Object(f))
                        .map_err(|e| bad(pos, format!("the OMM of {name:?}: {e}")))?;
                    out.push(e);
                }
            }
            Ok(_) => {}
        }
    }
    if out.is_empty() {
        return Err(OrbitError::Empty);
    }
    Ok(out)
}

/// Parses every element set in `text`: TLEs (two lines each, or three with a name line
/// before, as Celestrak and Space-Track write them; blank lines ignored), OMM JSON (one
/// object, or a list of them, as Celestrak's `FORMAT=json`), or OMM XML (CCSDS 502.0).
pub fn parse_elements(text: &str) -> Result<Vec<sgp4::Elements>, OrbitError> {
    let trimmed = text.trim_start();
    if trimmed.starts_with('<') {
        return parse_omm_xml(text);
    }
    if trimmed.starts_with('{') || trimmed.starts_with('[') {
        let parsed: Result<Vec<sgp4::Elements>, _> = if trimmed.starts_with('[') {
            serde_json::from_str(text)
        } else {
            serde_json::from_str(text).map(|e| vec![e])
        };
        let out = parsed.map_err(|e| OrbitError::Omm {
            message: e.to_string(),
        })?;
        return if out.is_empty() {
            Err(OrbitError::Empty)
        } else {
            Ok(out)
        };
    }
    let lines: Vec<(usize, &str)> = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end()))
        .filter(|(_, l)| !l.is_empty())
        .collect();
    let mut out = Vec::new();
    let mut k = 0;
    while k < lines.len() {
        let (at, first) = lines[k];
        let name = if first.starts_with("1 ") && first.len() == 69 {
            None
        } else {
            k += 1;
            // A name line: "0 NAME" (Space-Track's three-line form) or the name alone.
            Some(first.strip_prefix("0 ").unwrap_or(first).trim().to_string())
        };
        let Some(&(at1, l1)) = lines.get(k) else {
            return Err(OrbitError::Tle {
                line: at + 1,
                column: 1,
                what: "the text ends before line 1 of this TLE".into(),
            });
        };
        check_line(l1, 1, at1)?;
        let Some(&(at2, l2)) = lines.get(k + 1) else {
            return Err(OrbitError::Tle {
                line: at1 + 1,
                column: 1,
                what: "the text ends before line 2 of this TLE".into(),
            });
        };
        check_line(l2, 2, at2)?;
        let e = sgp4::Elements::from_tle(name, l1.as_bytes(), l2.as_bytes()).map_err(|e| {
            OrbitError::Tle {
                line: at1,
                column: 1,
                what: format!("{e} (lines {at1} and {at2})"),
            }
        })?;
        out.push(e);
        k += 2;
    }
    if out.is_empty() {
        return Err(OrbitError::Empty);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Vallado et al. (2006)'s first verification TLE (satellite 00005).
    const L1: &str = "1 00005U 58002B   00179.78495062  .00000023  00000-0  28098-4 0  4753";
    const L2: &str = "2 00005  34.2682 348.7242 1859667 331.7664  19.3264 10.82419157413667";

    #[test]
    fn two_and_three_line_sets_parse() {
        let two = parse_elements(&format!("{L1}\n{L2}\n")).unwrap();
        assert_eq!(two.len(), 1);
        assert_eq!(two[0].norad_id, 5);
        assert_eq!(two[0].object_name, None);
        let three = parse_elements(&format!(
            "VANGUARD 1\r\n{L1}\r\n{L2}\r\n\n0 AGAIN\n{L1}\n{L2}"
        ))
        .unwrap();
        assert_eq!(three.len(), 2);
        assert_eq!(three[0].object_name.as_deref(), Some("VANGUARD 1"));
        assert_eq!(three[1].object_name.as_deref(), Some("AGAIN"));
        assert!((three[0].inclination - 34.2682).abs() < 1e-12);
    }

    #[test]
    fn a_bad_line_names_its_line_column_and_sums() {
        let bad = L2.replace("10.82419157413667", "10.82419157413668");
        let e = parse_elements(&format!("NAME\n{L1}\n{bad}")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "TLE line 3, column 69: bad checksum: the line says 8, its columns 1-68 sum to 7 (mod 10)"
        );
        let short = &L1[..60];
        let e = parse_elements(&format!("{short}\n{L2}")).unwrap_err();
        assert!(
            matches!(
                e,
                OrbitError::Tle {
                    line: 2,
                    column: 1,
                    ..
                }
            ),
            "{e}"
        );
        let e = parse_elements(&format!("X\n{short}\n{L2}")).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("TLE line 2, column 61: a TLE line has 69 columns, this one 60"),
            "{e}"
        );
        let e = parse_elements(&format!("X\n{L1}")).unwrap_err();
        assert!(e.to_string().contains("ends before line 2"), "{e}");
        assert_eq!(parse_elements("\n\n").unwrap_err(), OrbitError::Empty);
    }

    #[test]
    fn omm_json_parses_as_the_tle_does() {
        let tle = &parse_elements(&format!("{L1}\n{L2}")).unwrap()[0];
        let omm = r#"[{"OBJECT_NAME":"VANGUARD 1","OBJECT_ID":"1958-002B","EPOCH":"2000-06-27T18:50:19.733568",
            "MEAN_MOTION":10.82419157,"ECCENTRICITY":0.1859667,"INCLINATION":34.2682,"RA_OF_ASC_NODE":348.7242,
            "ARG_OF_PERICENTER":331.7664,"MEAN_ANOMALY":19.3264,"EPHEMERIS_TYPE":0,"CLASSIFICATION_TYPE":"U",
            "NORAD_CAT_ID":5,"ELEMENT_SET_NO":475,"REV_AT_EPOCH":41366,"BSTAR":2.8098e-5,
            "MEAN_MOTION_DOT":2.3e-7,"MEAN_MOTION_DDOT":0}]"#;
        let e = &parse_elements(omm).unwrap()[0];
        assert_eq!(e.norad_id, tle.norad_id);
        assert!((e.mean_motion - tle.mean_motion).abs() < 1e-12);
        assert!((e.drag_term - tle.drag_term).abs() < 1e-15);
        let bad = parse_elements(r#"[{"OBJECT_NAME": 3}]"#).unwrap_err();
        assert!(matches!(bad, OrbitError::Omm { .. }), "{bad}");
        // The same OMM in CCSDS 502.0 XML, as Celestrak's FORMAT=xml lays it out.
        let xml = r#"<?xml version="1.0" encoding="UTF-8"?>
<ndm xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance">
<omm id="CCSDS_OMM_VERS" version="2.0">
<header><CREATION_DATE/><ORIGINATOR/></header>
<body><segment>
<metadata><OBJECT_NAME>VANGUARD 1</OBJECT_NAME><OBJECT_ID>1958-002B</OBJECT_ID>
<CENTER_NAME>EARTH</CENTER_NAME><REF_FRAME>TEME</REF_FRAME><TIME_SYSTEM>UTC</TIME_SYSTEM>
<MEAN_ELEMENT_THEORY>SGP4</MEAN_ELEMENT_THEORY></metadata>
<data><meanElements><EPOCH>2000-06-27T18:50:19.733568</EPOCH><MEAN_MOTION>10.82419157</MEAN_MOTION>
<ECCENTRICITY>.1859667</ECCENTRICITY><INCLINATION>34.2682</INCLINATION><RA_OF_ASC_NODE>348.7242</RA_OF_ASC_NODE>
<ARG_OF_PERICENTER>331.7664</ARG_OF_PERICENTER><MEAN_ANOMALY>19.3264</MEAN_ANOMALY></meanElements>
<tleParameters><EPHEMERIS_TYPE>0</EPHEMERIS_TYPE><CLASSIFICATION_TYPE>U</CLASSIFICATION_TYPE>
<NORAD_CAT_ID>5</NORAD_CAT_ID><ELEMENT_SET_NO>475</ELEMENT_SET_NO><REV_AT_EPOCH>41366</REV_AT_EPOCH>
<BSTAR>.28098E-4</BSTAR><MEAN_MOTION_DOT>2.3E-7</MEAN_MOTION_DOT><MEAN_MOTION_DDOT>0</MEAN_MOTION_DDOT>
</tleParameters></data></segment></body></omm>
</ndm>"#;
        let x = &parse_elements(xml).unwrap()[0];
        assert_eq!(x, e, "XML and JSON give one element set");
        let broken = xml.replace("</INCLINATION>", "</INCLINATIONX>");
        let err = parse_elements(&broken).unwrap_err().to_string();
        assert!(err.starts_with("OMM: XML line 10: ill-formed XML"), "{err}");
        assert!(err.contains("INCLINATIONX"), "{err}");
        let missing = xml.replace("<MEAN_MOTION>10.82419157</MEAN_MOTION>", "");
        let err = parse_elements(&missing).unwrap_err().to_string();
        assert!(
            err.contains("VANGUARD 1") && err.contains("MEAN_MOTION"),
            "{err}"
        );
    }
}
