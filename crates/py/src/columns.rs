//! JSON messages → columns: every leaf of every message flattened to a dotted name
//! (`telemetry.roll_rad`, `centre_px.0`, `corners_px.3.1`), one value per message.
//!
//! The messages are walked with serde's streaming visitor (no intermediate JSON values), keys in
//! the order they first appear. A column's type follows from its values: integers only and
//! present in every message → [`Column::Int`]; booleans only and present in every message →
//! [`Column::Bool`]; any string → [`Column::Str`] (None where absent); otherwise
//! [`Column::Float`] with NaN where a message lacks the field or it is null (integers and
//! booleans become numbers). A name that is only ever null while other messages have an object
//! or array there (`Option<[f64; 3]>` = null) gives no column of its own: its children are NaN
//! in those messages.

use std::collections::HashMap;
use std::fmt;
use std::fmt::Write as _;

use serde::de::{DeserializeSeed, Deserializer, MapAccess, SeqAccess, Visitor};

/// One flattened field.
#[derive(Debug, Clone, PartialEq)]
pub enum Column {
    Int(Vec<i64>),
    Float(Vec<f64>),
    Bool(Vec<bool>),
    Str(Vec<Option<String>>),
}

impl Column {
    pub fn len(&self) -> usize {
        match self {
            Column::Int(v) => v.len(),
            Column::Float(v) => v.len(),
            Column::Bool(v) => v.len(),
            Column::Str(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The columns of one topic, in the order their names first appear.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Columns {
    pub names: Vec<String>,
    pub columns: Vec<Column>,
    pub rows: usize,
}

impl Columns {
    /// The column called `name`.
    pub fn get(&self, name: &str) -> Option<&Column> {
        self.names
            .iter()
            .position(|n| n == name)
            .map(|i| &self.columns[i])
    }
}

/// A message that is not JSON: which one and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BadMessage {
    pub index: usize,
    pub reason: String,
}

/// Flattens `messages` (one JSON document each) into columns.
pub fn flatten<'a>(messages: impl IntoIterator<Item = &'a [u8]>) -> Result<Columns, BadMessage> {
    let mut b = Builder::default();
    for (i, m) in messages.into_iter().enumerate() {
        b.row = i;
        b.path.clear();
        let mut de = serde_json::Deserializer::from_slice(m);
        Node { b: &mut b }
            .deserialize(&mut de)
            .and_then(|()| de.end())
            .map_err(|e| BadMessage {
                index: i,
                reason: e.to_string(),
            })?;
        b.rows = i + 1;
    }
    Ok(b.finish())
}

#[derive(Debug, Clone, PartialEq)]
enum Cell {
    Missing,
    Null,
    Int(i64),
    UInt(u64),
    Float(f64),
    Bool(bool),
    Str(String),
}

#[derive(Debug, Default)]
struct Builder {
    index: HashMap<String, usize>,
    names: Vec<String>,
    cells: Vec<Vec<Cell>>,
    /// The dotted name of the value being visited.
    path: String,
    row: usize,
    rows: usize,
}

impl Builder {
    fn leaf(&mut self, cell: Cell) {
        let name = if self.path.is_empty() {
            "value"
        } else {
            self.path.as_str()
        };
        let i = match self.index.get(name) {
            Some(&i) => i,
            None => {
                let i = self.names.len();
                self.names.push(name.to_string());
                self.index.insert(name.to_string(), i);
                self.cells.push(Vec::new());
                i
            }
        };
        let column = &mut self.cells[i];
        if column.len() > self.row {
            // The same name twice in one message: the last one wins, as in a JSON object.
            column[self.row] = cell;
        } else {
            column.resize(self.row, Cell::Missing);
            column.push(cell);
        }
    }

    fn push_index(&mut self, i: usize) {
        if !self.path.is_empty() {
            self.path.push('.');
        }
        let _ = write!(self.path, "{i}");
    }

    fn finish(self) -> Columns {
        let rows = self.rows;
        let mut out = Columns {
            rows,
            ..Columns::default()
        };
        let parents: Vec<bool> = self
            .names
            .iter()
            .map(|n| {
                let prefix = format!("{n}.");
                self.names.iter().any(|m| m.starts_with(&prefix))
            })
            .collect();
        for ((name, mut cells), is_parent) in self.names.into_iter().zip(self.cells).zip(parents) {
            cells.resize(rows, Cell::Missing);
            let mut gaps = false;
            let (mut ints, mut bools, mut strs, mut floats, mut big) = (0, 0, 0, 0, false);
            for c in &cells {
                match c {
                    Cell::Missing | Cell::Null => gaps = true,
                    Cell::Int(_) => ints += 1,
                    Cell::UInt(u) => {
                        ints += 1;
                        big |= i64::try_from(*u).is_err();
                    }
                    Cell::Float(_) => floats += 1,
                    Cell::Bool(_) => bools += 1,
                    Cell::Str(_) => strs += 1,
                }
            }
            let values = ints + bools + strs + floats;
            if values == 0 && is_parent {
                continue;
            }
            let column = if strs > 0 {
                Column::Str(cells.into_iter().map(cell_text).collect())
            } else if !gaps && bools == rows && rows > 0 {
                Column::Bool(
                    cells
                        .iter()
                        .map(|c| matches!(c, Cell::Bool(true)))
                        .collect(),
                )
            } else if !gaps && ints == rows && rows > 0 && !big {
                Column::Int(
                    cells
                        .iter()
                        .map(|c| match c {
                            Cell::Int(i) => *i,
                            Cell::UInt(u) => *u as i64,
                            _ => 0,
                        })
                        .collect(),
                )
            } else {
                Column::Float(cells.iter().map(cell_number).collect())
            };
            out.names.push(name);
            out.columns.push(column);
        }
        out
    }
}

fn cell_number(c: &Cell) -> f64 {
    match c {
        Cell::Int(i) => *i as f64,
        Cell::UInt(u) => *u as f64,
        Cell::Float(f) => *f,
        Cell::Bool(b) => f64::from(u8::from(*b)),
        Cell::Missing | Cell::Null | Cell::Str(_) => f64::NAN,
    }
}

fn cell_text(c: Cell) -> Option<String> {
    match c {
        Cell::Str(s) => Some(s),
        Cell::Int(i) => Some(i.to_string()),
        Cell::UInt(u) => Some(u.to_string()),
        Cell::Float(f) => Some(f.to_string()),
        Cell::Bool(b) => Some(b.to_string()),
        Cell::Missing | Cell::Null => None,
    }
}

/// A value at the builder's current path.
struct Node<'b> {
    b: &'b mut Builder,
}

impl<'de> DeserializeSeed<'de> for Node<'_> {
    type Value = ();
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Node<'_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("any JSON value")
    }

    fn visit_bool<E>(self, v: bool) -> Result<(), E> {
        self.b.leaf(Cell::Bool(v));
        Ok(())
    }
    fn visit_i64<E>(self, v: i64) -> Result<(), E> {
        self.b.leaf(Cell::Int(v));
        Ok(())
    }
    fn visit_u64<E>(self, v: u64) -> Result<(), E> {
        self.b.leaf(Cell::UInt(v));
        Ok(())
    }
    fn visit_f64<E>(self, v: f64) -> Result<(), E> {
        self.b.leaf(Cell::Float(v));
        Ok(())
    }
    fn visit_str<E>(self, v: &str) -> Result<(), E> {
        self.b.leaf(Cell::Str(v.to_string()));
        Ok(())
    }
    fn visit_string<E>(self, v: String) -> Result<(), E> {
        self.b.leaf(Cell::Str(v));
        Ok(())
    }
    fn visit_unit<E>(self) -> Result<(), E> {
        self.b.leaf(Cell::Null);
        Ok(())
    }
    fn visit_none<E>(self) -> Result<(), E> {
        self.b.leaf(Cell::Null);
        Ok(())
    }
    fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_any(self)
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        let base = self.b.path.len();
        let mut i = 0;
        loop {
            self.b.push_index(i);
            let more = seq.next_element_seed(Node { b: &mut *self.b })?;
            self.b.path.truncate(base);
            if more.is_none() {
                return Ok(());
            }
            i += 1;
        }
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let base = self.b.path.len();
        while map
            .next_key_seed(Key {
                path: &mut self.b.path,
            })?
            .is_some()
        {
            map.next_value_seed(Node { b: &mut *self.b })?;
            self.b.path.truncate(base);
        }
        Ok(())
    }
}

/// An object key, appended to the path.
struct Key<'p> {
    path: &'p mut String,
}

impl<'de> DeserializeSeed<'de> for Key<'_> {
    type Value = ();
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_str(self)
    }
}

impl<'de> Visitor<'de> for Key<'_> {
    type Value = ();
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an object key")
    }
    fn visit_str<E>(self, v: &str) -> Result<(), E> {
        if !self.path.is_empty() {
            self.path.push('.');
        }
        self.path.push_str(v);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn cols(messages: &[&str]) -> Columns {
        flatten(messages.iter().map(|m| m.as_bytes())).unwrap()
    }

    #[test]
    fn nested_objects_and_arrays_get_dotted_names_in_order() {
        let c = cols(&[
            r#"{"t_ns":1,"centre_px":[1.5,2.5],"telemetry":{"roll_rad":0.0,"armed":true}}"#,
            r#"{"t_ns":2,"centre_px":[3.5,4.5],"telemetry":{"roll_rad":0.25,"armed":false}}"#,
        ]);
        assert_eq!(
            c.names,
            [
                "t_ns",
                "centre_px.0",
                "centre_px.1",
                "telemetry.roll_rad",
                "telemetry.armed"
            ]
        );
        assert_eq!(c.get("t_ns"), Some(&Column::Int(vec![1, 2])));
        assert_eq!(c.get("centre_px.1"), Some(&Column::Float(vec![2.5, 4.5])));
        assert_eq!(
            c.get("telemetry.roll_rad"),
            Some(&Column::Float(vec![0.0, 0.25]))
        );
        assert_eq!(
            c.get("telemetry.armed"),
            Some(&Column::Bool(vec![true, false]))
        );
        assert_eq!(c.rows, 2);
    }

    #[test]
    fn missing_and_null_values_are_nan_and_null_parents_vanish() {
        let c = cols(&[
            r#"{"kind":"velocity","vx_mps":0.5,"v":[1.0,2.0],"nis":null,"n":3}"#,
            r#"{"kind":"land","v":null,"nis":1.5}"#,
        ]);
        assert_eq!(
            c.get("kind"),
            Some(&Column::Str(vec![
                Some("velocity".into()),
                Some("land".into())
            ]))
        );
        let Some(Column::Float(vx)) = c.get("vx_mps") else {
            panic!("{:?}", c.get("vx_mps"))
        };
        assert_eq!(vx[0], 0.5);
        assert!(vx[1].is_nan());
        let Some(Column::Float(v1)) = c.get("v.1") else {
            panic!()
        };
        assert!(v1[0] == 2.0 && v1[1].is_nan());
        assert!(c.get("v").is_none(), "{:?}", c.names);
        let Some(Column::Float(nis)) = c.get("nis") else {
            panic!()
        };
        assert!(nis[0].is_nan() && nis[1] == 1.5);
        // An integer field missing from one message cannot stay integer.
        let Some(Column::Float(n)) = c.get("n") else {
            panic!("{:?}", c.get("n"))
        };
        assert!(n[0] == 3.0 && n[1].is_nan());
    }

    #[test]
    fn an_always_null_field_is_a_nan_column() {
        let c = cols(&[r#"{"a":null}"#, r#"{"a":null}"#]);
        let Some(Column::Float(a)) = c.get("a") else {
            panic!()
        };
        assert!(a.iter().all(|x| x.is_nan()));
    }

    #[test]
    fn huge_unsigned_integers_become_floats_and_strings_win() {
        let c = cols(&[r#"{"u":18446744073709551615,"m":"x"}"#, r#"{"u":1,"m":2}"#]);
        assert_eq!(
            c.get("u"),
            Some(&Column::Float(vec![18446744073709551615.0, 1.0]))
        );
        assert_eq!(
            c.get("m"),
            Some(&Column::Str(vec![Some("x".into()), Some("2".into())]))
        );
    }

    #[test]
    fn bad_json_names_the_message() {
        let err = flatten([&b"{\"a\":1}"[..], &b"{\"a\":"[..]]).unwrap_err();
        assert_eq!(err.index, 1);
        let err = flatten([&b"{} trailing"[..]]).unwrap_err();
        assert_eq!(err.index, 0);
    }

    #[test]
    fn a_scalar_message_is_a_value_column_and_empty_input_has_no_rows() {
        let c = cols(&["1", "2"]);
        assert_eq!(c.get("value"), Some(&Column::Int(vec![1, 2])));
        let c = cols(&[]);
        assert_eq!(c.rows, 0);
        assert!(c.names.is_empty());
    }
}
