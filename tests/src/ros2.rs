//! What a ROS 2 tool does with a recording, written from the ROS 2 rules alone (not from the
//! Rust payloads): the naming rules of rosidl for message types and fields, and a reader of
//! plain CDR (XCDR1, little-endian) driven by a `ros2msg` schema text. A recording passes
//! when every channel's schema obeys the rules and every message decodes to exactly its
//! length.

/// A primitive of the ROS 2 interface definition language.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Prim {
    Bool,
    Byte,
    Char,
    Int8,
    Uint8,
    Int16,
    Uint16,
    Int32,
    Uint32,
    Int64,
    Uint64,
    Float32,
    Float64,
    String,
}

impl Prim {
    fn parse(t: &str) -> Option<Self> {
        Some(match t {
            "bool" => Self::Bool,
            "byte" => Self::Byte,
            "char" => Self::Char,
            "int8" => Self::Int8,
            "uint8" => Self::Uint8,
            "int16" => Self::Int16,
            "uint16" => Self::Uint16,
            "int32" => Self::Int32,
            "uint32" => Self::Uint32,
            "int64" => Self::Int64,
            "uint64" => Self::Uint64,
            "float32" => Self::Float32,
            "float64" => Self::Float64,
            "string" => Self::String,
            _ => return None,
        })
    }

    /// Size and CDR alignment; a string is a u32 length (NUL included) then its bytes.
    fn size(self) -> usize {
        match self {
            Self::Bool | Self::Byte | Self::Char | Self::Int8 | Self::Uint8 => 1,
            Self::Int16 | Self::Uint16 => 2,
            Self::Int32 | Self::Uint32 | Self::Float32 | Self::String => 4,
            Self::Int64 | Self::Uint64 | Self::Float64 => 8,
        }
    }
}

/// How many of a field: one, a fixed array `T[N]`, or a sequence `T[]` / `T[<=N]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Count {
    One,
    Fixed(usize),
    Sequence(Option<usize>),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Field {
    pub name: String,
    pub prim: Prim,
    pub count: Count,
}

/// A decoded value: integers widened, floats as f64, arrays and strings as their elements.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Int(i128),
    Float(f64),
    Text(String),
    Array(Vec<Value>),
}

impl Value {
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Self::Int(i) => Some(*i as f64),
            Self::Float(f) => Some(*f),
            _ => None,
        }
    }
}

/// rosidl's rule for field names and package names: lower case, starting with a letter,
/// letters, digits and single inner underscores.
pub fn valid_field_name(n: &str) -> bool {
    let mut chars = n.chars();
    chars.next().is_some_and(|c| c.is_ascii_lowercase())
        && n.chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
        && !n.contains("__")
        && !n.ends_with('_')
}

/// rosidl's rule for message names: CamelCase, starting with an upper-case letter, letters
/// and digits only.
pub fn valid_message_name(n: &str) -> bool {
    n.chars().next().is_some_and(|c| c.is_ascii_uppercase())
        && n.chars().all(|c| c.is_ascii_alphanumeric())
}

/// A `ros2msg` schema: its fields in order.
#[derive(Debug, Clone, PartialEq)]
pub struct Schema {
    pub fields: Vec<Field>,
}

impl Schema {
    /// Parses a schema of primitive fields (comments and blank lines allowed) and checks the
    /// type name `package/msg/Name` and every field name against the naming rules.
    pub fn parse(type_name: &str, text: &str) -> Result<Self, String> {
        let parts: Vec<&str> = type_name.split('/').collect();
        match parts.as_slice() {
            [pkg, "msg", name] if valid_field_name(pkg) && valid_message_name(name) => {}
            _ => {
                return Err(format!(
                    "{type_name:?} is not a valid ROS 2 message type name"
                ));
            }
        }
        let mut fields = Vec::new();
        for line in text.lines() {
            let line = line.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let mut words = line.split_whitespace();
            let (Some(ty), Some(name), None) = (words.next(), words.next(), words.next()) else {
                return Err(format!("{type_name}: cannot read the line {line:?}"));
            };
            if !valid_field_name(name) {
                return Err(format!("{type_name}: {name:?} is an invalid field name"));
            }
            let (base, count) = match ty.split_once('[') {
                None => (ty, Count::One),
                Some((base, rest)) => {
                    let inner = rest
                        .strip_suffix(']')
                        .ok_or_else(|| format!("{type_name}: bad array type {ty:?}"))?;
                    let count = if inner.is_empty() {
                        Count::Sequence(None)
                    } else if let Some(max) = inner.strip_prefix("<=") {
                        Count::Sequence(Some(max.parse().map_err(|_| format!("bad bound {ty:?}"))?))
                    } else {
                        Count::Fixed(inner.parse().map_err(|_| format!("bad size {ty:?}"))?)
                    };
                    (base, count)
                }
            };
            let prim = Prim::parse(base)
                .ok_or_else(|| format!("{type_name}: {base:?} is not a ROS 2 primitive type"))?;
            fields.push(Field {
                name: name.to_owned(),
                prim,
                count,
            });
        }
        if fields.is_empty() {
            return Err(format!("{type_name}: no fields"));
        }
        Ok(Self { fields })
    }

    /// Decodes one message (with its 4-byte encapsulation header) as plain CDR: every
    /// primitive aligned to its size from the start of the body. The message must end where
    /// the last field ends (up to CDR's final alignment to 4).
    pub fn decode(&self, data: &[u8]) -> Result<Vec<(String, Value)>, String> {
        let header = data.get(..4).ok_or("shorter than the CDR header")?;
        if header[..2] != [0x00, 0x01] {
            return Err(format!(
                "encapsulation {:02x}{:02x} is not CDR little-endian",
                header[0], header[1]
            ));
        }
        let mut r = Reader {
            body: &data[4..],
            pos: 0,
        };
        let mut out = Vec::with_capacity(self.fields.len());
        for f in &self.fields {
            let value = match f.count {
                Count::One => r.prim(f.prim)?,
                Count::Fixed(n) => Value::Array(r.many(f.prim, n)?),
                Count::Sequence(max) => {
                    let n = r.u32()? as usize;
                    if max.is_some_and(|m| n > m) {
                        return Err(format!("{}: {n} elements over the bound", f.name));
                    }
                    Value::Array(r.many(f.prim, n)?)
                }
            };
            out.push((f.name.clone(), value));
        }
        let end = r.pos;
        if r.body.len() != end && r.body.len() != end.next_multiple_of(4) {
            return Err(format!(
                "{} bytes after the header, the fields end at {end}",
                r.body.len()
            ));
        }
        Ok(out)
    }
}

struct Reader<'a> {
    body: &'a [u8],
    pos: usize,
}

impl Reader<'_> {
    fn take(&mut self, align: usize, n: usize) -> Result<&[u8], String> {
        let start = self.pos.next_multiple_of(align);
        let b = self.body.get(start..start + n).ok_or_else(|| {
            format!(
                "message ends at {} inside a field at {start}",
                self.body.len()
            )
        })?;
        self.pos = start + n;
        Ok(b)
    }

    fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(4, 4)?.try_into().unwrap()))
    }

    fn many(&mut self, p: Prim, n: usize) -> Result<Vec<Value>, String> {
        (0..n).map(|_| self.prim(p)).collect()
    }

    fn prim(&mut self, p: Prim) -> Result<Value, String> {
        let n = p.size();
        if p == Prim::String {
            let len = self.u32()? as usize;
            let b = self.take(1, len)?;
            let text = b.strip_suffix(&[0]).ok_or("string without its NUL")?;
            return Ok(Value::Text(String::from_utf8_lossy(text).into_owned()));
        }
        let b = self.take(n, n)?;
        let mut w = [0u8; 8];
        w[..n].copy_from_slice(b);
        let u = u64::from_le_bytes(w);
        Ok(match p {
            Prim::Float32 => Value::Float(f32::from_le_bytes(b.try_into().unwrap()) as f64),
            Prim::Float64 => Value::Float(f64::from_bits(u)),
            Prim::Int8 => Value::Int(b[0] as i8 as i128),
            Prim::Int16 => Value::Int(u as u16 as i16 as i128),
            Prim::Int32 => Value::Int(u as u32 as i32 as i128),
            Prim::Int64 => Value::Int(u as i64 as i128),
            _ => Value::Int(u as i128),
        })
    }
}

/// Checks every channel of an MCAP recording as a ROS 2 reader would: `cdr` messages with a
/// `ros2msg` schema whose names obey the rules, every message decoding from the schema text.
/// Returns the number of messages per topic.
pub fn check_recording(
    path: &std::path::Path,
) -> Result<std::collections::BTreeMap<String, u64>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut schemas: std::collections::BTreeMap<u16, Schema> = Default::default();
    let mut counts = std::collections::BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).map_err(|e| e.to_string())? {
        let m = m.map_err(|e| e.to_string())?;
        let ch = &m.channel;
        let schema = match schemas.entry(ch.id) {
            std::collections::btree_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::btree_map::Entry::Vacant(slot) => {
                let sc = ch
                    .schema
                    .as_ref()
                    .ok_or_else(|| format!("{}: no schema", ch.topic))?;
                if ch.message_encoding != "cdr" || sc.encoding != "ros2msg" {
                    return Err(format!(
                        "{}: {} messages with a {} schema, not cdr with ros2msg",
                        ch.topic, ch.message_encoding, sc.encoding
                    ));
                }
                let text =
                    std::str::from_utf8(&sc.data).map_err(|e| format!("{}: {e}", sc.name))?;
                slot.insert(Schema::parse(&sc.name, text)?)
            }
        };
        schema
            .decode(&m.data)
            .map_err(|e| format!("{} message at {} ns: {e}", ch.topic, m.log_time))?;
        *counts.entry(ch.topic.clone()).or_insert(0) += 1;
    }
    Ok(counts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_naming_rules_of_rosidl() {
        for ok in ["seq", "t_ns", "base_accel_mps2", "a1"] {
            assert!(valid_field_name(ok), "{ok}");
        }
        for bad in ["_pad", "pad_", "a__b", "Seq", "1a", "", "t-ns"] {
            assert!(!valid_field_name(bad), "{bad}");
        }
        assert!(valid_message_name("RigStatus"));
        assert!(!valid_message_name("rig_status"));
        assert!(Schema::parse("rig_msgs/msg/RigStatus", "uint32 _pad\n").is_err());
        assert!(Schema::parse("rig_msgs/RigStatus", "uint32 a\n").is_err());
        assert!(Schema::parse("rig_msgs/msg/A", "uint31 a\n").is_err());
    }

    #[test]
    fn decodes_plain_cdr_with_its_alignment() {
        let s = Schema::parse(
            "p/msg/M",
            "uint8 a\nfloat64 b  # comment\nuint8[3] c\nstring d\nint16[] e\nuint32 f\n",
        )
        .unwrap();
        let mut m = vec![0, 1, 0, 0];
        m.push(7); // a at 0
        m.extend([0; 7]); // b aligned to 8
        m.extend(2.5f64.to_le_bytes());
        m.extend([1, 2, 3]); // c at 16
        m.push(0); // d aligned to 4 (20)
        m.extend(3u32.to_le_bytes());
        m.extend(b"hi\0");
        m.push(0); // e aligned to 4 (28)
        m.extend(2u32.to_le_bytes());
        m.extend((-2i16).to_le_bytes());
        m.extend(5i16.to_le_bytes());
        m.extend(9u32.to_le_bytes()); // f at 36
        let v = s.decode(&m).unwrap();
        assert_eq!(v[0].1, Value::Int(7));
        assert_eq!(v[1].1, Value::Float(2.5));
        assert_eq!(
            v[2].1,
            Value::Array(vec![Value::Int(1), Value::Int(2), Value::Int(3)])
        );
        assert_eq!(v[3].1, Value::Text("hi".into()));
        assert_eq!(v[4].1, Value::Array(vec![Value::Int(-2), Value::Int(5)]));
        assert_eq!(v[5].1, Value::Int(9));
        // One byte short, or four too many: not this schema's message.
        assert!(s.decode(&m[..m.len() - 1]).is_err());
        let mut long = m.clone();
        long.extend([0; 8]);
        assert!(s.decode(&long).is_err());
    }

    /// The fields of a payload as its derived `Debug` prints them: `Name { a: 1, b: [0, 1] }`.
    fn debug_fields(text: &str) -> Vec<(String, String)> {
        let body = &text[text.find('{').unwrap() + 1..text.rfind('}').unwrap()];
        let (mut out, mut depth, mut cur) = (Vec::new(), 0, String::new());
        for c in body.chars().chain([',']) {
            match c {
                '[' => depth += 1,
                ']' => depth -= 1,
                _ => {}
            }
            if c == ',' && depth == 0 {
                if let Some((k, v)) = cur.split_once(':') {
                    out.push((k.trim().to_owned(), v.trim().to_owned()));
                }
                cur.clear();
            } else {
                cur.push(c);
            }
        }
        out
    }

    /// Every stored payload, filled with distinct values, decodes from its schema text alone
    /// to the values of the Rust struct's own fields, in the struct's order and names.
    #[test]
    fn every_stored_payload_decodes_from_its_schema_text() {
        use rig_client::mcapfmt::{STREAMS, encode};
        use rig_protocol::{
            AccelSample, CoilCommand, DaqStatus, Event, RigStatus, SimTruth, Telemetry, Topic,
        };
        fn check<T: Topic + std::fmt::Debug>(value: T) {
            let stream = STREAMS.iter().find(|s| s.suffix == T::SUFFIX).unwrap();
            let schema = Schema::parse(stream.schema, &stream.schema_text()).unwrap();
            let mut buf = Vec::new();
            encode(&value, &mut buf);
            let decoded = schema.decode(&buf).unwrap();
            let expected = debug_fields(&format!("{value:?}"));
            let names: Vec<&str> = decoded.iter().map(|(n, _)| n.as_str()).collect();
            let want: Vec<&str> = expected.iter().map(|(n, _)| n.as_str()).collect();
            assert_eq!(names, want, "{}", stream.schema);
            for ((name, got), (_, text)) in decoded.iter().zip(&expected) {
                let ok = match got {
                    Value::Array(items) => {
                        let printed: Vec<String> = items
                            .iter()
                            .map(|v| v.as_f64().unwrap().to_string())
                            .collect();
                        format!("[{}]", printed.join(", ")) == *text
                    }
                    v => v.as_f64().unwrap() == text.parse::<f64>().unwrap(),
                };
                assert!(ok, "{}.{name}: {got:?} vs {text}", stream.schema);
            }
        }
        // Distinct bytes everywhere: a field read at the wrong offset cannot pass.
        fn filled<T: Topic + Default>() -> T {
            let mut v = T::default();
            // SAFETY: the payloads are #[repr(C)] integers, floats and byte arrays without
            // padding, for which every bit pattern is valid.
            let bytes = unsafe {
                std::slice::from_raw_parts_mut(&mut v as *mut T as *mut u8, size_of::<T>())
            };
            for (i, b) in bytes.iter_mut().enumerate() {
                *b = (i * 7 + 3) as u8 & 0x3f;
            }
            v
        }
        check(filled::<AccelSample>());
        check(filled::<CoilCommand>());
        check(filled::<Telemetry>());
        check(filled::<Event>());
        check(filled::<RigStatus>());
        check(filled::<SimTruth>());
        check(filled::<DaqStatus>());
    }
}
