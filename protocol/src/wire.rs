//! A message's postcard encoding field by field: which bytes each field takes, its wire type
//! and its value. What `docs/protocol.md` shows for every message, so that someone writing a
//! node in another language sees every byte; a test checks that the fields' bytes, end to end,
//! are [`crate::encode`]'s.
//!
//! [`fields`] walks a value through serde as postcard does (structs and tuples without framing,
//! sequences after a varint length, options after a tag byte, enums after a varint variant
//! index) and takes each scalar's bytes from postcard itself.

use serde::ser::{self, Serialize};

/// One scalar of an encoding: where it is, what it is and its bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WireField {
    /// Dotted path, `[i]` for an element: `header.seq`, `encoder_counts[1]`,
    /// `counters.plant.watchdog_trips`; a variant's fields are under its name.
    pub path: String,
    /// How it is encoded, e.g. `u64 varint`, `i64 zigzag varint`, `f64 LE`.
    pub wire: &'static str,
    /// The value, as Rust prints it (a variant by its name in the JSON view).
    pub value: String,
    pub bytes: Vec<u8>,
}

/// Why a value could not be walked (a type postcard cannot encode either).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct WireError(String);

impl ser::Error for WireError {
    fn custom<T: std::fmt::Display>(msg: T) -> Self {
        WireError(msg.to_string())
    }
}

/// The fields of `value`'s encoding, in wire order.
pub fn fields<T: Serialize>(value: &T) -> Result<Vec<WireField>, WireError> {
    let mut walker = Walker::default();
    value.serialize(&mut walker)?;
    Ok(walker.fields)
}

#[derive(Default)]
struct Walker {
    path: Vec<String>,
    fields: Vec<WireField>,
}

impl Walker {
    fn path(&self) -> String {
        let mut out = String::new();
        for part in &self.path {
            if !(out.is_empty() || part.starts_with('[')) {
                out.push('.');
            }
            out.push_str(part);
        }
        out
    }

    /// A scalar: postcard's own bytes for it.
    fn scalar<T: Serialize + ?Sized>(
        &mut self,
        wire: &'static str,
        value: String,
        scalar: &T,
    ) -> Result<(), WireError> {
        let bytes = postcard::to_allocvec(scalar).map_err(|e| WireError(e.to_string()))?;
        self.fields.push(WireField {
            path: self.path(),
            wire,
            value,
            bytes,
        });
        Ok(())
    }

    /// A sequence's or map's length (a varint, as postcard writes a usize).
    fn length(&mut self, len: Option<usize>) -> Result<(), WireError> {
        let len = len.ok_or_else(|| WireError("a sequence of unknown length".into()))?;
        self.scalar("length varint", len.to_string(), &(len as u64))
    }

    /// An enum's variant index, then its fields under its name.
    fn variant(&mut self, index: u32, variant: &'static str) -> Result<(), WireError> {
        self.scalar("variant index varint", variant.to_string(), &index)
    }

    fn nested<T: Serialize + ?Sized>(&mut self, part: String, value: &T) -> Result<(), WireError> {
        self.path.push(part);
        let result = value.serialize(&mut *self);
        self.path.pop();
        result
    }
}

macro_rules! scalars {
    ($($method:ident: $t:ty => $wire:expr),* $(,)?) => {
        $(fn $method(self, v: $t) -> Result<(), WireError> {
            self.scalar($wire, v.to_string(), &v)
        })*
    };
}

impl<'a> ser::Serializer for &'a mut Walker {
    type Ok = ();
    type Error = WireError;
    type SerializeSeq = Elements<'a>;
    type SerializeTuple = Elements<'a>;
    type SerializeTupleStruct = Elements<'a>;
    type SerializeTupleVariant = Elements<'a>;
    type SerializeMap = Elements<'a>;
    type SerializeStruct = Fields<'a>;
    type SerializeStructVariant = Fields<'a>;

    scalars! {
        serialize_bool: bool => "bool (one byte)",
        serialize_i8: i8 => "i8 (one byte)",
        serialize_i16: i16 => "i16 zigzag varint",
        serialize_i32: i32 => "i32 zigzag varint",
        serialize_i64: i64 => "i64 zigzag varint",
        serialize_i128: i128 => "i128 zigzag varint",
        serialize_u8: u8 => "u8 (one byte)",
        serialize_u16: u16 => "u16 varint",
        serialize_u32: u32 => "u32 varint",
        serialize_u64: u64 => "u64 varint",
        serialize_u128: u128 => "u128 varint",
        serialize_f32: f32 => "f32 LE",
        serialize_f64: f64 => "f64 LE",
        serialize_char: char => "char (length varint, UTF-8)",
    }

    fn serialize_str(self, v: &str) -> Result<(), WireError> {
        self.scalar("string (length varint, UTF-8)", format!("{v:?}"), v)
    }

    fn serialize_bytes(self, v: &[u8]) -> Result<(), WireError> {
        self.scalar(
            "bytes (length varint, bytes)",
            format!("{} bytes", v.len()),
            &serde_bytes_of(v),
        )
    }

    fn serialize_none(self) -> Result<(), WireError> {
        self.scalar("option tag", "none".into(), &0u8)
    }

    fn serialize_some<T: Serialize + ?Sized>(self, value: &T) -> Result<(), WireError> {
        self.scalar("option tag", "some".into(), &1u8)?;
        value.serialize(self)
    }

    fn serialize_unit(self) -> Result<(), WireError> {
        Ok(())
    }

    fn serialize_unit_struct(self, _: &'static str) -> Result<(), WireError> {
        Ok(())
    }

    fn serialize_unit_variant(
        self,
        _: &'static str,
        index: u32,
        variant: &'static str,
    ) -> Result<(), WireError> {
        self.variant(index, variant)
    }

    fn serialize_newtype_struct<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        value: &T,
    ) -> Result<(), WireError> {
        value.serialize(self)
    }

    fn serialize_newtype_variant<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        index: u32,
        variant: &'static str,
        value: &T,
    ) -> Result<(), WireError> {
        self.variant(index, variant)?;
        self.nested(variant.to_string(), value)
    }

    fn serialize_seq(self, len: Option<usize>) -> Result<Elements<'a>, WireError> {
        self.length(len)?;
        Ok(Elements::new(self))
    }

    fn serialize_tuple(self, _: usize) -> Result<Elements<'a>, WireError> {
        Ok(Elements::new(self))
    }

    fn serialize_tuple_struct(self, _: &'static str, _: usize) -> Result<Elements<'a>, WireError> {
        Ok(Elements::new(self))
    }

    fn serialize_tuple_variant(
        self,
        _: &'static str,
        index: u32,
        variant: &'static str,
        _: usize,
    ) -> Result<Elements<'a>, WireError> {
        self.variant(index, variant)?;
        self.path.push(variant.to_string());
        Ok(Elements::new(self).popping())
    }

    fn serialize_map(self, len: Option<usize>) -> Result<Elements<'a>, WireError> {
        self.length(len)?;
        Ok(Elements::new(self))
    }

    fn serialize_struct(self, _: &'static str, _: usize) -> Result<Fields<'a>, WireError> {
        Ok(Fields {
            walker: self,
            pop: false,
        })
    }

    fn serialize_struct_variant(
        self,
        _: &'static str,
        index: u32,
        variant: &'static str,
        _: usize,
    ) -> Result<Fields<'a>, WireError> {
        self.variant(index, variant)?;
        self.path.push(variant.to_string());
        Ok(Fields {
            walker: self,
            pop: true,
        })
    }
}

/// Bytes as postcard writes `serialize_bytes`: a length, then the bytes.
fn serde_bytes_of(v: &[u8]) -> Vec<u8> {
    let mut out = postcard::to_allocvec(&(v.len() as u64)).unwrap_or_default();
    out.extend_from_slice(v);
    out
}

/// The elements of a sequence, tuple or map, each under `[i]`.
pub struct Elements<'a> {
    walker: &'a mut Walker,
    next: usize,
    pop: bool,
}

impl<'a> Elements<'a> {
    fn new(walker: &'a mut Walker) -> Self {
        Elements {
            walker,
            next: 0,
            pop: false,
        }
    }

    /// Pops the variant's name from the path at the end.
    fn popping(self) -> Self {
        Elements { pop: true, ..self }
    }

    fn element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), WireError> {
        let part = format!("[{}]", self.next);
        self.next += 1;
        self.walker.nested(part, value)
    }

    fn finish(self) -> Result<(), WireError> {
        if self.pop {
            self.walker.path.pop();
        }
        Ok(())
    }
}

impl ser::SerializeSeq for Elements<'_> {
    type Ok = ();
    type Error = WireError;
    fn serialize_element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), WireError> {
        self.element(value)
    }
    fn end(self) -> Result<(), WireError> {
        self.finish()
    }
}

impl ser::SerializeTuple for Elements<'_> {
    type Ok = ();
    type Error = WireError;
    fn serialize_element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), WireError> {
        self.element(value)
    }
    fn end(self) -> Result<(), WireError> {
        self.finish()
    }
}

impl ser::SerializeTupleStruct for Elements<'_> {
    type Ok = ();
    type Error = WireError;
    fn serialize_field<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), WireError> {
        self.element(value)
    }
    fn end(self) -> Result<(), WireError> {
        self.finish()
    }
}

impl ser::SerializeTupleVariant for Elements<'_> {
    type Ok = ();
    type Error = WireError;
    fn serialize_field<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), WireError> {
        self.element(value)
    }
    fn end(self) -> Result<(), WireError> {
        self.finish()
    }
}

impl ser::SerializeMap for Elements<'_> {
    type Ok = ();
    type Error = WireError;
    fn serialize_key<T: Serialize + ?Sized>(&mut self, key: &T) -> Result<(), WireError> {
        self.walker.nested(format!("[{}].key", self.next), key)
    }
    fn serialize_value<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), WireError> {
        let part = format!("[{}].value", self.next);
        self.next += 1;
        self.walker.nested(part, value)
    }
    fn end(self) -> Result<(), WireError> {
        self.finish()
    }
}

/// The fields of a struct (or struct variant), each under its name.
pub struct Fields<'a> {
    walker: &'a mut Walker,
    pop: bool,
}

impl Fields<'_> {
    fn field<T: Serialize + ?Sized>(&mut self, key: &str, value: &T) -> Result<(), WireError> {
        self.walker.nested(key.to_string(), value)
    }

    fn finish(self) -> Result<(), WireError> {
        if self.pop {
            self.walker.path.pop();
        }
        Ok(())
    }
}

impl ser::SerializeStruct for Fields<'_> {
    type Ok = ();
    type Error = WireError;
    fn serialize_field<T: Serialize + ?Sized>(
        &mut self,
        key: &'static str,
        value: &T,
    ) -> Result<(), WireError> {
        self.field(key, value)
    }
    fn end(self) -> Result<(), WireError> {
        self.finish()
    }
}

impl ser::SerializeStructVariant for Fields<'_> {
    type Ok = ();
    type Error = WireError;
    fn serialize_field<T: Serialize + ?Sized>(
        &mut self,
        key: &'static str,
        value: &T,
    ) -> Result<(), WireError> {
        self.field(key, value)
    }
    fn end(self) -> Result<(), WireError> {
        self.finish()
    }
}
