//! `touchdown.read_log`, `Log` and `Table`.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use numpy::{PyArray1, PyArrayDyn, PyArrayMethods};
use pyo3::exceptions::{
    PyFileNotFoundError, PyImportError, PyIndexError, PyKeyError, PyValueError,
};
use pyo3::prelude::*;
use pyo3::types::{IntoPyDict, PyDict, PyList};

use crate::columns::{self, Column, Columns};
use crate::convert::{guard, json_to_py};
use crate::images::{self, Shape};
use record::{ChunkDecoder, MessageRef, SelectedLog};

/// Threads that decompress a log and decode its frames.
fn workers() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

/// A log's JSON channels as columns, and the reader's result.
struct Loaded {
    log: SelectedLog,
    tables: Vec<(usize, Result<Columns, String>)>,
}

fn load(path: PathBuf) -> Result<Loaded, record::RecordError> {
    // The JSON channels in memory; frames only located (their chunks are not even
    // decompressed), to be decoded when asked for.
    let log = record::read_selected(&path, workers(), |c| c.message_encoding == "json")?;
    let kept: Vec<usize> = (0..log.channels.len())
        .filter(|&i| log.loaded[i].is_some())
        .collect();
    // Tables are independent: flatten them on all cores.
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = Mutex::new(Vec::with_capacity(kept.len()));
    std::thread::scope(|scope| {
        for _ in 0..workers().min(kept.len()).max(1) {
            scope.spawn(|| {
                loop {
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(&i) = kept.get(k) else { break };
                    let Some(messages) = log.loaded[i].as_ref() else {
                        continue;
                    };
                    let table = columns::flatten(messages.messages()).map_err(|e| {
                        format!(
                            "{}: message {} (at {} ns) is not valid JSON: {}",
                            log.channels[i].topic,
                            e.index,
                            messages.log_time_ns.get(e.index).copied().unwrap_or(0),
                            e.reason
                        )
                    });
                    if let Ok(mut r) = results.lock() {
                        r.push((i, table));
                    }
                }
            });
        }
    });
    let mut tables = results.into_inner().unwrap_or_default();
    tables.sort_by_key(|(i, _)| *i);
    Ok(Loaded { log, tables })
}

/// Reads an MCAP log written by touchdown (or any MCAP file with JSON channels).
///
/// Every JSON channel becomes a :class:`Table` of numpy columns, built in Rust. Camera frames
/// are located but decoded only when asked for (:meth:`Log.image`, :meth:`Log.images`): the
/// chunks that hold only frames are not even decompressed until then. A truncated log (a
/// killed run) reads up to its last whole chunk: see :attr:`Log.complete` and
/// :attr:`Log.error`. A damaged chunk is skipped and the rest still read, with a
/// RuntimeWarning naming it (and :attr:`Log.skipped_chunks`); a damaged chunk of frames shows
/// only when its frames are decoded (a ValueError naming it).
///
/// Raises FileNotFoundError when there is no such file, ValueError when it is not MCAP.
#[pyfunction]
#[pyo3(signature = (path))]
pub fn read_log(py: Python<'_>, path: PathBuf) -> PyResult<PyLog> {
    guard(|| {
        if !path.exists() {
            return Err(PyFileNotFoundError::new_err(format!(
                "no log file {}",
                path.display()
            )));
        }
        let loaded = py.detach(|| load(path.clone())).map_err(|e| match e {
            record::RecordError::Io { ref source, .. }
                if source.kind() == std::io::ErrorKind::NotFound =>
            {
                PyFileNotFoundError::new_err(format!("{e}: {source}"))
            }
            record::RecordError::Io { ref source, .. } => {
                PyValueError::new_err(format!("{e}: {source}"))
            }
            other => PyValueError::new_err(other.to_string()),
        })?;
        // Data lost in the middle of a log must not pass unnoticed: say so the Python way.
        let skipped = &loaded.log.recovery.skipped_chunks;
        if !skipped.is_empty() {
            let places: Vec<String> = skipped.iter().map(ToString::to_string).collect();
            let message = format!(
                "{}: skipped {} damaged chunk{} (their messages are lost; the rest was read): {}",
                path.display(),
                skipped.len(),
                if skipped.len() == 1 { "" } else { "s" },
                places.join("; ")
            );
            let text = std::ffi::CString::new(message)
                .map_err(|e| PyValueError::new_err(format!("internal: {e}")))?;
            PyErr::warn(
                py,
                py.get_type::<pyo3::exceptions::PyRuntimeWarning>().as_any(),
                &text,
                1,
            )?;
        }
        PyLog::new(py, loaded)
    })
}

/// One channel of a log as columns: ``table["telemetry.roll_rad"]`` is a numpy array with one
/// value per message.
///
/// Column names are the JSON fields flattened with dots (``centre_px.0``,
/// ``command.vx_mps``). Integer-only fields present in every message are int64, booleans
/// present in every message are bool, other numbers float64 with NaN where a message lacks the
/// field or it is null; string fields are lists of str (None where absent).
#[pyclass(module = "touchdown._native", name = "Table", frozen)]
#[derive(Debug)]
pub struct PyTable {
    topic: String,
    schema_name: String,
    rows: usize,
    columns: Py<PyDict>,
    names: Vec<String>,
    log_time_ns: Py<PyArray1<i64>>,
}

fn column_to_py<'py>(py: Python<'py>, c: Column) -> PyResult<Bound<'py, PyAny>> {
    Ok(match c {
        Column::Int(v) => PyArray1::from_vec(py, v).into_any(),
        Column::Float(v) => PyArray1::from_vec(py, v).into_any(),
        Column::Bool(v) => PyArray1::from_vec(py, v).into_any(),
        Column::Str(v) => PyList::new(py, v)?.into_any(),
    })
}

impl PyTable {
    fn new(
        py: Python<'_>,
        topic: &str,
        schema_name: &str,
        columns: Columns,
        log_time_ns: &[u64],
    ) -> PyResult<Self> {
        let dict = PyDict::new(py);
        let rows = columns.rows;
        let names = columns.names.clone();
        for (name, c) in columns.names.into_iter().zip(columns.columns) {
            dict.set_item(name, column_to_py(py, c)?)?;
        }
        let times: Vec<i64> = log_time_ns.iter().map(|&t| t as i64).collect();
        Ok(Self {
            topic: topic.to_string(),
            schema_name: schema_name.to_string(),
            rows,
            columns: dict.unbind(),
            names,
            log_time_ns: PyArray1::from_vec(py, times).unbind(),
        })
    }
}

#[pymethods]
impl PyTable {
    /// The channel's topic, e.g. ``/pipeline/track``.
    #[getter]
    fn topic(&self) -> &str {
        &self.topic
    }

    /// The channel's schema name, e.g. ``touchdown.TrackState``.
    #[getter]
    fn schema_name(&self) -> &str {
        &self.schema_name
    }

    /// Column name → numpy array (or list of str for string fields).
    #[getter]
    fn columns(&self, py: Python<'_>) -> Py<PyDict> {
        self.columns.clone_ref(py)
    }

    /// Each message's log time, ns (int64).
    #[getter]
    fn log_time_ns(&self, py: Python<'_>) -> Py<PyArray1<i64>> {
        self.log_time_ns.clone_ref(py)
    }

    /// Column names, in the order they first appear in the messages.
    fn keys(&self) -> Vec<String> {
        self.names.clone()
    }

    fn __len__(&self) -> usize {
        self.rows
    }

    fn __contains__(&self, name: &str) -> bool {
        self.names.iter().any(|n| n == name)
    }

    fn __iter__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        PyList::new(py, &self.names)?
            .try_iter()
            .map(|i| i.into_any())
    }

    fn __getitem__<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
        match self.columns.bind(py).get_item(name)? {
            Some(c) => Ok(c),
            None => {
                let mut near: Vec<&str> = self
                    .names
                    .iter()
                    .filter(|n| n.starts_with(name) || name.starts_with(n.as_str()))
                    .map(String::as_str)
                    .collect();
                if near.is_empty() {
                    near = self.names.iter().take(12).map(String::as_str).collect();
                }
                Err(PyKeyError::new_err(format!(
                    "{} has no field {name:?}; it has {}{}",
                    self.topic,
                    near.join(", "),
                    if near.len() < self.names.len() {
                        ", …"
                    } else {
                        ""
                    }
                )))
            }
        }
    }

    /// The table as a pandas DataFrame, indexed by ``log_time_ns``. Needs pandas
    /// (``pip install touchdown[pandas]``).
    fn to_pandas<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let pandas = py.import("pandas").map_err(|e| {
            PyImportError::new_err(format!(
                "Table.to_pandas needs pandas, which is not installed ({e}); \
                 pip install pandas (or touchdown[pandas])"
            ))
        })?;
        let index = pandas.call_method(
            "Index",
            (self.log_time_ns.bind(py),),
            Some(&[("name", "log_time_ns")].into_py_dict(py)?),
        )?;
        let kwargs = PyDict::new(py);
        kwargs.set_item("index", index)?;
        pandas.call_method("DataFrame", (self.columns.bind(py),), Some(&kwargs))
    }

    fn __repr__(&self) -> String {
        format!(
            "Table({:?}, {} rows, {} columns)",
            self.topic,
            self.rows,
            self.names.len()
        )
    }
}

/// A log read by :func:`read_log`.
#[pyclass(module = "touchdown._native", name = "Log", frozen)]
#[derive(Debug)]
pub struct PyLog {
    log: SelectedLog,
    tables: Py<PyDict>,
    metadata: Py<PyDict>,
    summary: Py<PyAny>,
    config: String,
    /// The last chunk decompressed for a frame, for the next frame from the same chunk.
    cache: Mutex<Option<(u32, Arc<Vec<u8>>)>>,
}

impl PyLog {
    fn new(py: Python<'_>, loaded: Loaded) -> PyResult<Self> {
        let Loaded { log, tables } = loaded;
        let dict = PyDict::new(py);
        for (i, t) in tables {
            let columns = t.map_err(PyValueError::new_err)?;
            let channel = &log.channels[i];
            let times = log.loaded[i]
                .as_ref()
                .map(|k| k.log_time_ns.as_slice())
                .unwrap_or(&[]);
            let table = PyTable::new(py, &channel.topic, &channel.schema_name, columns, times)?;
            dict.set_item(&channel.topic, Py::new(py, table)?)?;
        }
        let metadata = PyDict::new(py);
        for (name, record) in &log.metadata {
            let inner = PyDict::new(py);
            for (k, v) in record {
                inner.set_item(k, v)?;
            }
            metadata.set_item(name, inner)?;
        }
        let summary = log
            .metadata
            .get(record::METADATA_SUMMARY)
            .and_then(|m| m.get(record::SUMMARY_KEY))
            .and_then(|text| serde_json::from_str::<serde_json::Value>(text).ok());
        let summary = match summary {
            Some(v) => json_to_py(py, &v)?.unbind(),
            None => py.None(),
        };
        let config = log
            .metadata
            .get(record::METADATA_RUN)
            .and_then(|m| m.get(record::metadata_keys::CONFIG))
            .cloned()
            .unwrap_or_default();
        Ok(Self {
            log,
            tables: dict.unbind(),
            metadata: metadata.unbind(),
            summary,
            config,
            cache: Mutex::new(None),
        })
    }

    /// The image channel on `topic` and its frames' locations.
    fn image_channel(&self, topic: &str) -> PyResult<(usize, &[MessageRef])> {
        let Some(i) = self.log.channel_index(topic) else {
            return Err(PyValueError::new_err(format!(
                "{} has no channel {topic:?} (it has {})",
                self.log.path.display(),
                self.log
                    .channels
                    .iter()
                    .map(|c| c.topic.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        };
        let schema = &self.log.channels[i].schema_name;
        if schema != "foxglove.RawImage" && schema != "foxglove.CompressedImage" {
            return Err(PyValueError::new_err(format!(
                "{topic} is not an image channel (schema {schema:?})"
            )));
        }
        Ok((i, &self.log.located[i]))
    }

    /// The decompressed chunk `index`, from the cache or the file.
    fn chunk(&self, index: u32) -> Result<Arc<Vec<u8>>, String> {
        if let Ok(cache) = self.cache.lock()
            && let Some((i, buf)) = cache.as_ref()
            && *i == index
        {
            return Ok(buf.clone());
        }
        let mut buf = Vec::new();
        self.log
            .load_chunk(index, &mut ChunkDecoder::default(), &mut buf)
            .map_err(|e| e.to_string())?;
        let buf = Arc::new(buf);
        if let Ok(mut cache) = self.cache.lock() {
            *cache = Some((index, buf.clone()));
        }
        Ok(buf)
    }

    /// One frame: its shape and tight pixels.
    fn decode_one(&self, channel: usize, r: &MessageRef) -> Result<(Shape, Vec<u8>), String> {
        let chunk = match r.chunk {
            Some(c) => Some(self.chunk(c)?),
            None => None,
        };
        let bytes = self
            .log
            .message_data(r, chunk.as_ref().map(|c| c.as_slice()))
            .map_err(|e| e.to_string())?;
        let c = &self.log.channels[channel];
        images::decode(&c.schema_name, &c.topic, r.log_time_ns, &bytes)
    }

    /// Every frame of `channel` into `out` (frames of `shape`, back to back), on all cores.
    fn decode_all(&self, channel: usize, shape: Shape, out: &mut [u8]) -> Result<(), String> {
        let refs = &self.log.located[channel];
        let c = &self.log.channels[channel];
        // Work units: the frames of one chunk (or one frame outside chunks).
        let mut units: Vec<Unit<'_>> = Vec::new();
        for (r, slot) in refs.iter().zip(out.chunks_exact_mut(shape.bytes())) {
            let source = r.chunk;
            match units.last_mut() {
                Some((s, items)) if *s == source && source.is_some() => items.push((*r, slot)),
                _ => units.push((source, vec![(*r, slot)])),
            }
        }
        units.reverse();
        let queue = Mutex::new(units);
        let error: Mutex<Option<String>> = Mutex::new(None);
        std::thread::scope(|scope| {
            for _ in 0..workers() {
                scope.spawn(|| {
                    let mut decoder = ChunkDecoder::default();
                    let mut buf = Vec::new();
                    loop {
                        let unit = queue.lock().ok().and_then(|mut q| q.pop());
                        let Some((source, items)) = unit else { break };
                        let result = (|| -> Result<(), String> {
                            let chunk = match source {
                                Some(i) => {
                                    self.log
                                        .load_chunk(i, &mut decoder, &mut buf)
                                        .map_err(|e| e.to_string())?;
                                    Some(buf.as_slice())
                                }
                                None => None,
                            };
                            for (r, slot) in items {
                                let bytes = self
                                    .log
                                    .message_data(&r, chunk)
                                    .map_err(|e| e.to_string())?;
                                images::decode_into(
                                    &c.schema_name,
                                    &c.topic,
                                    r.log_time_ns,
                                    &bytes,
                                    shape,
                                    slot,
                                )?;
                            }
                            Ok(())
                        })();
                        if let Err(e) = result {
                            if let Ok(mut q) = queue.lock() {
                                q.clear();
                            }
                            if let Ok(mut first) = error.lock() {
                                first.get_or_insert(e);
                            }
                            break;
                        }
                    }
                });
            }
        });
        match error.into_inner().ok().flatten() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}

/// The frames of one chunk (None: frames outside chunks, one each) and where each goes.
type Unit<'a> = (Option<u32>, Vec<(MessageRef, &'a mut [u8])>);

fn frame_dims(n: Option<usize>, shape: Shape) -> Vec<usize> {
    let mut dims: Vec<usize> = n.into_iter().collect();
    dims.push(shape.height_px as usize);
    dims.push(shape.width_px as usize);
    if shape.channels == 3 {
        dims.push(3);
    }
    dims
}

#[pymethods]
impl PyLog {
    /// The file it was read from.
    #[getter]
    fn path(&self) -> PathBuf {
        self.log.path.clone()
    }

    /// Topic → :class:`Table`, one per JSON channel.
    #[getter]
    fn tables(&self, py: Python<'_>) -> Py<PyDict> {
        self.tables.clone_ref(py)
    }

    /// Every channel's topic, in file order (JSON, images, protobuf alike).
    #[getter]
    fn topics(&self) -> Vec<String> {
        self.log.channels.iter().map(|c| c.topic.clone()).collect()
    }

    /// Every channel: ``topic``, ``schema_name``, ``message_encoding``, ``count``.
    #[getter]
    fn channels<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let list = PyList::empty(py);
        for c in &self.log.channels {
            let d = PyDict::new(py);
            d.set_item("topic", &c.topic)?;
            d.set_item("schema_name", &c.schema_name)?;
            d.set_item("message_encoding", &c.message_encoding)?;
            d.set_item("count", c.count)?;
            list.append(d)?;
        }
        Ok(list)
    }

    /// Metadata records: name → {key: value}. touchdown writes ``touchdown`` (config, seed,
    /// version, command_line, run) and ``summary`` (json).
    #[getter]
    fn metadata(&self, py: Python<'_>) -> Py<PyDict> {
        self.metadata.clone_ref(py)
    }

    /// The run's full config as TOML text ("" if the log has none).
    #[getter]
    fn config(&self) -> &str {
        &self.config
    }

    /// The run's seed, if it was logged.
    #[getter]
    fn seed(&self) -> Option<u64> {
        self.log
            .metadata
            .get(record::METADATA_RUN)
            .and_then(|m| m.get(record::metadata_keys::SEED))
            .and_then(|s| s.parse().ok())
    }

    /// The run's summary (the JSON that ``touchdown sim --json`` prints, without ``log``), or
    /// None when the run did not finish writing it.
    #[getter]
    fn summary(&self, py: Python<'_>) -> Py<PyAny> {
        self.summary.clone_ref(py)
    }

    /// The file was read to its footer and no chunk was skipped: nothing was lost (the chunks
    /// of frames are checked when their frames are decoded).
    #[getter]
    fn complete(&self) -> bool {
        self.log.recovery.complete
    }

    /// Damaged chunks that were skipped (the rest of the file was still read), in file order:
    /// dicts with ``offset`` and ``length`` (bytes), ``start_time_ns`` and ``end_time_ns`` (the
    /// log times the chunk covered) and ``reason``.
    #[getter]
    fn skipped_chunks<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let list = PyList::empty(py);
        for c in &self.log.recovery.skipped_chunks {
            let d = PyDict::new(py);
            d.set_item("offset", c.offset)?;
            d.set_item("length", c.length)?;
            d.set_item("start_time_ns", c.message_start_time_ns)?;
            d.set_item("end_time_ns", c.message_end_time_ns)?;
            d.set_item("reason", &c.reason)?;
            list.append(d)?;
        }
        Ok(list)
    }

    /// Messages recovered, all channels.
    #[getter]
    fn recovered_messages(&self) -> u64 {
        self.log.recovery.messages
    }

    /// Why reading stopped before the end of the file (None when it read to the end).
    #[getter]
    fn error(&self) -> Option<String> {
        self.log.recovery.error.clone()
    }

    /// Frames on ``topic`` (0 if the log has no such channel).
    #[pyo3(signature = (topic = "/camera/image"))]
    fn image_count(&self, topic: &str) -> usize {
        self.log
            .channel_index(topic)
            .map(|i| self.log.located[i].len())
            .unwrap_or(0)
    }

    /// Log times of the frames on ``topic``, ns (int64).
    #[pyo3(signature = (topic = "/camera/image"))]
    fn image_times<'py>(
        &self,
        py: Python<'py>,
        topic: &str,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let (_, refs) = self.image_channel(topic)?;
        let times: Vec<i64> = refs.iter().map(|r| r.log_time_ns as i64).collect();
        Ok(PyArray1::from_vec(py, times))
    }

    /// Frame ``i`` of ``topic`` (negative counts from the end), decoded: uint8 (H, W) for gray,
    /// (H, W, 3) RGB for colour.
    #[pyo3(signature = (i, topic = "/camera/image"))]
    fn image<'py>(
        &self,
        py: Python<'py>,
        i: i64,
        topic: &str,
    ) -> PyResult<Bound<'py, PyArrayDyn<u8>>> {
        guard(|| {
            let (channel, refs) = self.image_channel(topic)?;
            let n = refs.len() as i64;
            let k = if i < 0 { i + n } else { i };
            if !(0..n).contains(&k) {
                return Err(PyIndexError::new_err(format!(
                    "frame {i} of {topic}: it has {n} frames"
                )));
            }
            let r = refs[k as usize];
            let (shape, pixels) = py
                .detach(|| self.decode_one(channel, &r))
                .map_err(|e| PyValueError::new_err(format!("{topic} frame {k}: {e}")))?;
            let array = PyArray1::from_vec(py, pixels);
            array.reshape(frame_dims(None, shape))
        })
    }

    /// Every frame of ``topic`` as one uint8 array (N, H, W) or (N, H, W, 3), decoded on all
    /// cores. The frames must share one size.
    #[pyo3(signature = (topic = "/camera/image"))]
    fn images<'py>(&self, py: Python<'py>, topic: &str) -> PyResult<Bound<'py, PyArrayDyn<u8>>> {
        guard(|| {
            let (channel, refs) = self.image_channel(topic)?;
            let Some(first) = refs.first().copied() else {
                return Ok(PyArrayDyn::zeros(py, vec![0, 0, 0], false));
            };
            let (shape, _) = py
                .detach(|| self.decode_one(channel, &first))
                .map_err(|e| PyValueError::new_err(format!("{topic} frame 0: {e}")))?;
            let array = PyArrayDyn::<u8>::zeros(py, frame_dims(Some(refs.len()), shape), false);
            {
                let mut rw = array.readwrite();
                let out = rw
                    .as_slice_mut()
                    .map_err(|e| PyValueError::new_err(format!("internal: {e}")))?;
                py.detach(|| self.decode_all(channel, shape, out))
                    .map_err(|e| PyValueError::new_err(format!("{topic}: {e}")))?;
            }
            Ok(array)
        })
    }

    fn __repr__(&self) -> String {
        format!(
            "Log({:?}, {} channels, {} messages{})",
            self.log.path.display().to_string(),
            self.log.channels.len(),
            self.log.recovery.messages,
            match (
                &self.log.recovery.error,
                self.log.recovery.skipped_chunks.len()
            ) {
                (Some(_), _) => ", truncated".to_string(),
                (None, 0) => String::new(),
                (None, n) => format!(", {n} damaged chunks skipped"),
            }
        )
    }
}
