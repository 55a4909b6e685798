//! Image training sets from the rendered scene: `handover sim images`.
//!
//! For each frame NAME: `images/NAME.png` (8-bit RGB), `images/NAME.xml`
//! (Pascal VOC exactly as labelImg writes it), `depth/NAME.png` (16-bit
//! grayscale, millimetres, 0 = no reading), and one row of `index.csv`.
//! Box coordinates are VOC's 1-based inclusive pixels (labelImg clamps its
//! minimum to 1 for the same reason); `truncated` follows labelImg's rule
//! (the box touches the image border).
//!
//! Frames render on worker threads and are written in frame order, so the
//! output is byte-identical whatever the thread count.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use crate::domain::ActionClass;
use crate::sim::receiver::subject_name;
use crate::sim::render::scene::{GroundTruth, LabelRegion, ObjectKind, Renderer, FINGERS};
use crate::sim::render::Frame;
use crate::sim::session::{Session, Trial};
pub use crate::voc::{Voc, VocError, VocObject};

#[derive(Debug, thiserror::Error)]
pub enum ImagesError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: cannot encode PNG: {message}", path.display())]
    Png { path: PathBuf, message: String },
    #[error("{}: {message}", path.display())]
    Unreadable { path: PathBuf, message: String },
    #[error("{}: folder is not empty; pass --force to write into it anyway", dir.display())]
    NotEmpty { dir: PathBuf },
    #[error(transparent)]
    Voc(#[from] VocError),
    #[error("{}: {source}", path.display())]
    Description {
        path: PathBuf,
        #[source]
        source: crate::sim::render::description::DescriptionError,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ImagesError + '_ {
    move |source| ImagesError::Io { path: path.to_path_buf(), source }
}

/// Renders `count` items on `threads` workers (`render(i)` must depend on
/// `i` only) and lets `body` take them in index order through the closure
/// it is given (`None` after the last). Workers stop when `body` returns.
pub fn ordered<T: Send, R>(
    count: usize,
    threads: usize,
    render: impl Fn(usize) -> T + Sync,
    body: impl FnOnce(&mut dyn FnMut() -> Option<T>) -> R,
) -> R {
    if threads <= 1 || count < 2 {
        let mut i = 0;
        let mut next = || {
            let item = (i < count).then(|| render(i));
            i += 1;
            item
        };
        return body(&mut next);
    }
    let counter = AtomicUsize::new(0);
    std::thread::scope(|s| {
        let (tx, rx) = std::sync::mpsc::sync_channel::<(usize, T)>(threads * 4);
        for _ in 0..threads {
            let (tx, counter, render) = (tx.clone(), &counter, &render);
            s.spawn(move || loop {
                let i = counter.fetch_add(1, Ordering::Relaxed);
                if i >= count || tx.send((i, render(i))).is_err() {
                    break;
                }
            });
        }
        drop(tx);
        let (mut pending, mut want) = (BTreeMap::new(), 0usize);
        let mut next = move || loop {
            if let Some(item) = pending.remove(&want) {
                want += 1;
                return Some(item);
            }
            match rx.recv() {
                Ok((i, item)) => {
                    pending.insert(i, item);
                }
                Err(_) => return None,
            }
        };
        let result = body(&mut next);
        // Dropping the receiver releases workers blocked on a full channel.
        counter.store(count, Ordering::Relaxed);
        drop(next);
        result
    })
}

/// [`ordered`] for a writer that takes every item: `write(i, item)`.
pub fn in_order<T: Send, E>(
    count: usize,
    threads: usize,
    render: impl Fn(usize) -> T + Sync,
    mut write: impl FnMut(usize, T) -> Result<(), E>,
) -> Result<(), E> {
    ordered(count, threads, render, |next| {
        for i in 0..count {
            match next() {
                Some(item) => write(i, item)?,
                None => break,
            }
        }
        Ok(())
    })
}

/// 8-bit RGB PNG.
pub fn png_rgb(width: u32, height: u32, rgb: &[u8]) -> Result<Vec<u8>, String> {
    encode(width, height, png::ColorType::Rgb, png::BitDepth::Eight, rgb)
}

/// 16-bit grayscale PNG (PNG stores samples big-endian).
pub fn png_gray16(width: u32, height: u32, v: &[u16]) -> Result<Vec<u8>, String> {
    let be: Vec<u8> = v.iter().flat_map(|d| d.to_be_bytes()).collect();
    encode(width, height, png::ColorType::Grayscale, png::BitDepth::Sixteen, &be)
}

fn encode(w: u32, h: u32, c: png::ColorType, d: png::BitDepth, data: &[u8]) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    let mut e = png::Encoder::new(&mut out, w, h);
    e.set_color(c);
    e.set_depth(d);
    let mut wr = e.write_header().map_err(|e| e.to_string())?;
    wr.write_image_data(data).map_err(|e| e.to_string())?;
    wr.finish().map_err(|e| e.to_string())?;
    Ok(out)
}

/// The labelled boxes of a frame: thumb tip, visible finger tips, object.
pub fn voc_objects(gt: &GroundTruth, width: u32, height: u32) -> Vec<VocObject> {
    let mut v = Vec::new();
    for t in &gt.tips {
        if let Some(b) = &t.bbox {
            let name = if t.digit == 0 { "thumb_tip" } else { "finger_tip" };
            v.push(VocObject { difficult: t.difficult(), ..Voc::object(name, b.bounds(), width, height) });
        }
    }
    if let Some(b) = &gt.object_box {
        v.push(Voc::object("object", b.bounds(), width, height));
    }
    v
}

/// One frame to render: session time, frame index, its trial.
#[derive(Clone, Copy, Debug)]
pub struct FrameRef<'a> {
    pub index: u64,
    pub t_s: f64,
    pub trial: Option<&'a Trial>,
}

/// Frame `n` of a session's camera at `period_ns`, as a dump carries it
/// (`dump::session`): taken at `n` periods, in the trial running then.
pub fn camera_frame(session: &Session, period_ns: u64, n: u64) -> FrameRef<'_> {
    let t_s = (n * period_ns) as f64 * 1e-9;
    FrameRef { index: n, t_s, trial: session.trial_at(t_s) }
}

/// How many camera frames a dump of `session` carries at `period_ns`.
pub fn camera_frame_count(session: &Session, period_ns: u64) -> u64 {
    ((session.duration_s() * 1e9) as u64).div_ceil(period_ns.max(1))
}

/// Every camera frame a dump of `session` carries at `period_ns`, in order.
pub fn camera_frames(session: &Session, period_ns: u64) -> impl Iterator<Item = FrameRef<'_>> {
    (0..camera_frame_count(session, period_ns)).map(move |n| camera_frame(session, period_ns, n))
}

/// Every `every`-th frame of a session at `rate_hz`.
pub fn session_frames(session: &Session, rate_hz: f64, every: u64) -> Vec<FrameRef<'_>> {
    let n = (session.duration_s() * rate_hz).floor() as u64;
    (0..n)
        .step_by(every.max(1) as usize)
        .map(|index| {
            let t_s = index as f64 / rate_hz;
            FrameRef { index, t_s, trial: session.trial_at(t_s) }
        })
        .collect()
}

/// A small set for a person to look at: each action once, mid-action (a
/// bump at its touch), each from another subject, the object kinds in turn
/// (each twice). Six frames keep the committed sample small: noisy
/// colour PNGs hardly compress.
pub fn sample_frames(session: &Session, rate_hz: f64) -> (Vec<FrameRef<'_>>, Vec<ObjectKind>) {
    let (mut frames, mut kinds) = (Vec::new(), Vec::new());
    for (n, action) in ActionClass::ALL.into_iter().enumerate() {
        let mut of_action = session.trials.iter().filter(|t| t.action == action);
        let count = of_action.clone().count();
        let Some(tr) = of_action.nth(n * 3 % count.max(1)) else { continue };
        let a = tr.start_s + tr.timeline.action_start_s();
        let t = if action == ActionClass::Bump { a + 0.03 } else { a + 0.8 };
        let index = (t * rate_hz).round() as u64;
        frames.push(FrameRef { index, t_s: index as f64 / rate_hz, trial: Some(tr) });
        kinds.push(ObjectKind::ALL[kinds.len() % 3]);
    }
    (frames, kinds)
}

/// The renderer for frame `i` of a set: `objects` overrides the object
/// choice per frame (the sample set).
fn for_frame(renderer: &Renderer, objects: Option<&[ObjectKind]>, i: usize) -> Renderer {
    match objects.and_then(|o| o.get(i)) {
        Some(&k) => {
            Renderer { objects: crate::sim::render::scene::ObjectChoice::Fixed(k), ..renderer.clone() }
        }
        None => renderer.clone(),
    }
}

/// What `write_set` wrote.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SetSummary {
    pub frames: usize,
    pub boxes: usize,
    pub bytes: u64,
}

/// Fails unless `dir` is missing or empty, or `force`.
pub fn check_out_dir(dir: &Path, force: bool) -> Result<(), ImagesError> {
    match std::fs::read_dir(dir) {
        Ok(entries) => {
            let empty = entries.into_iter().next().is_none();
            if empty || force {
                Ok(())
            } else {
                Err(ImagesError::NotEmpty { dir: dir.to_path_buf() })
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(ImagesError::Io { path: dir.to_path_buf(), source: e }),
    }
}

/// The files of one frame, encoded (on a worker thread).
struct Encoded {
    name: String,
    rgb_png: Vec<u8>,
    depth_png: Vec<u8>,
    xml: String,
    csv: String,
    boxes: usize,
    frame: Frame,
    gt: GroundTruth,
}

/// Renders and writes `frames` into `dir` (see the module docs). `objects`
/// overrides the renderer's object choice per frame (the sample set).
/// `progress` is told after each frame.
pub fn write_set(
    dir: &Path,
    renderer: &Renderer,
    frames: &[FrameRef<'_>],
    objects: Option<&[ObjectKind]>,
    threads: usize,
    mut progress: impl FnMut(usize),
    mut each: impl FnMut(&Frame, &GroundTruth),
) -> Result<SetSummary, ImagesError> {
    let (images, depth) = (dir.join("images"), dir.join("depth"));
    for d in [&images, &depth] {
        std::fs::create_dir_all(d).map_err(io(d))?;
    }
    // labelImg writes the image's path as the labeller saw it: absolute.
    let abs_images = std::path::absolute(&images).unwrap_or_else(|_| images.clone());
    let mut csv = String::from("name,trial,subject,action,time_s,grasped,object");
    for f in FINGERS {
        let _ = write!(csv, ",{f}_x,{f}_y,{f}_z");
    }
    csv.push('\n');
    let mut summary = SetSummary::default();
    let render = |i: usize| -> Result<Encoded, ImagesError> {
        let f = &frames[i];
        let r = for_frame(renderer, objects, i);
        let (frame, gt) = r.frame(f.trial, f.t_s, f.index);
        let k = &frame.camera;
        let name = format!("frame_{:06}", f.index);
        let png_err = |path: PathBuf| move |message| ImagesError::Png { path, message };
        let rgb_png = png_rgb(k.color.width, k.color.height, &frame.rgb)
            .map_err(png_err(images.join(format!("{name}.png"))))?;
        let depth_png = png_gray16(k.depth.width, k.depth.height, &frame.depth_mm)
            .map_err(png_err(depth.join(format!("{name}.png"))))?;
        let objects = voc_objects(&gt, k.color.width, k.color.height);
        let voc = Voc {
            folder: "images".into(),
            filename: format!("{name}.png"),
            path: abs_images.join(format!("{name}.png")).display().to_string(),
            width: k.color.width,
            height: k.color.height,
            depth: 3,
            objects,
        };
        let mut row = String::new();
        let (trial, subject, action) = match f.trial {
            Some(t) => (t.index.to_string(), subject_name(&t.subject), t.action.name()),
            None => (String::new(), String::new(), ""),
        };
        let object = if gt.object_drawn { gt.object.name() } else { "none" };
        let _ = write!(row, "{name},{trial},{subject},{action},{:.4},{},{object}", f.t_s, gt.grasped);
        for d in 0..5 {
            match gt.tips.get(d) {
                Some(t) => {
                    let _ = write!(row, ",{:.5},{:.5},{:.5}", t.point.x, t.point.y, t.point.z);
                }
                None => row.push_str(",,,"),
            }
        }
        row.push('\n');
        Ok(Encoded {
            name,
            rgb_png,
            depth_png,
            xml: voc.to_xml(),
            csv: row,
            boxes: voc.objects.len(),
            frame,
            gt,
        })
    };
    in_order(frames.len(), threads, render, |i, e| -> Result<(), ImagesError> {
        let e = e?;
        for (path, bytes) in [
            (images.join(format!("{}.png", e.name)), &e.rgb_png[..]),
            (images.join(format!("{}.xml", e.name)), e.xml.as_bytes()),
            (depth.join(format!("{}.png", e.name)), &e.depth_png[..]),
        ] {
            std::fs::write(&path, bytes).map_err(io(&path))?;
            summary.bytes += bytes.len() as u64;
        }
        csv.push_str(&e.csv);
        summary.frames += 1;
        summary.boxes += e.boxes;
        each(&e.frame, &e.gt);
        progress(i + 1);
        Ok(())
    })?;
    let index = dir.join("index.csv");
    std::fs::write(&index, csv.as_bytes()).map_err(io(&index))?;
    summary.bytes += csv.len() as u64;
    Ok(summary)
}

/// The scene description of `frames` (`sim::render::description`), as
/// `dir/scene.jsonl`: what a second renderer draws the same set from, its
/// frame names those of [`write_set`]. `objects` as there. Returns the bytes
/// written. Written as it goes (a session's description is gigabytes with
/// the mesh hand).
pub fn write_descriptions<'a>(
    dir: &Path,
    renderer: &Renderer,
    frames: impl IntoIterator<Item = FrameRef<'a>>,
    objects: Option<&[ObjectKind]>,
    hands: &str,
    depth_sensor: &str,
) -> Result<u64, ImagesError> {
    use crate::sim::render::description::{
        self, FrameDescription, Header, TrialDescription, TruthDescription,
    };
    use std::io::Write as _;
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let path = dir.join("scene.jsonl");
    let file = std::fs::File::create(&path).map_err(io(&path))?;
    let mut out = std::io::BufWriter::new(file);
    let mut bytes = 0u64;
    let mut put = |text: &str| -> Result<(), ImagesError> {
        out.write_all(text.as_bytes()).and_then(|()| out.write_all(b"\n")).map_err(io(&path))?;
        bytes += text.len() as u64 + 1;
        Ok(())
    };
    put(&description::line(&Header::new(&renderer.camera, hands, depth_sensor, renderer.seed)))?;
    for (i, f) in frames.into_iter().enumerate() {
        let r = for_frame(renderer, objects, i);
        let (scene, truth) = r.scene(f.trial, f.t_s, f.index);
        let trial = f.trial.map(|t| TrialDescription {
            index: t.index,
            subject: subject_name(&t.subject),
            action: t.action.name().to_string(),
        });
        let truth = TruthDescription::of(&truth);
        let d = FrameDescription::of(&scene, format!("frame_{:06}", f.index), f.index, f.t_s, trial, truth);
        // What a reader would refuse is never written (JSON has no NaN: it
        // would read as null).
        d.scene(i + 2).map_err(|source| ImagesError::Description { path: path.clone(), source })?;
        put(&description::line(&d))?;
    }
    out.flush().map_err(io(&path))?;
    Ok(bytes)
}

/// An 8-bit RGB PNG (as `write_set` or a second renderer writes it): size
/// and samples.
pub fn read_rgb_png(path: &Path) -> Result<(u32, u32, Vec<u8>), ImagesError> {
    let (w, h, colour, rgb) = read_png(path)?;
    if colour != png::ColorType::Rgb || rgb.len() != w as usize * h as usize * 3 {
        return Err(ImagesError::Unreadable {
            path: path.to_path_buf(),
            message: format!("{colour:?}, not 8-bit RGB"),
        });
    }
    Ok((w, h, rgb))
}

/// A 16-bit grayscale PNG of depth in millimetres: size and readings.
pub fn read_depth_png(path: &Path) -> Result<(u32, u32, Vec<u16>), ImagesError> {
    let (w, h, colour, be) = read_png(path)?;
    if colour != png::ColorType::Grayscale || be.len() != w as usize * h as usize * 2 {
        return Err(ImagesError::Unreadable {
            path: path.to_path_buf(),
            message: "not 16-bit grayscale".into(),
        });
    }
    Ok((w, h, be.chunks_exact(2).map(|c| u16::from_be_bytes([c[0], c[1]])).collect()))
}

/// A PNG's size, colour type and samples (16-bit ones big-endian, as stored).
fn read_png(path: &Path) -> Result<(u32, u32, png::ColorType, Vec<u8>), ImagesError> {
    let file = std::fs::File::open(path).map_err(io(path))?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::EXPAND);
    let bad =
        |e: png::DecodingError| ImagesError::Unreadable { path: path.to_path_buf(), message: e.to_string() };
    let mut reader = decoder.read_info().map_err(bad)?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).map_err(bad)?;
    buf.truncate(info.buffer_size());
    Ok((info.width, info.height, info.color_type, buf))
}

/// A session's camera frames drawn by another renderer: a folder as
/// training/blender/render_scene.py writes it from the session's scene
/// description (`handover sim session --scene`): images/NAME.png,
/// depth/NAME.png and index.csv, NAME `frame_NNNNNN` the frame's index.
/// Each frame is checked against the session that asks for it (its time and
/// trial in index.csv, the images' sizes against the camera), so a folder
/// drawn from another session, seed or camera is refused, never mixed in.
pub struct RenderedSet {
    dir: PathBuf,
    /// index.csv's rows by frame index.
    rows: BTreeMap<u64, SetRow>,
}

/// What index.csv says of a frame: where, and the trial and time it shows.
struct SetRow {
    line: usize,
    /// Index, subject and action; `None` between trials.
    trial: Option<(u32, String, String)>,
    time_s: f64,
}

impl RenderedSet {
    pub fn open(dir: &Path) -> Result<RenderedSet, ImagesError> {
        let path = dir.join("index.csv");
        let text = std::fs::read_to_string(&path).map_err(io(&path))?;
        let bad = |line: usize, message: String| ImagesError::Unreadable {
            path: path.clone(),
            message: format!("line {line}: {message}"),
        };
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
        let col = |name: &str| {
            header.iter().position(|h| *h == name).ok_or_else(|| bad(1, format!("no column {name:?}")))
        };
        let (name_col, trial_col, time_col) = (col("name")?, col("trial")?, col("time_s")?);
        let (subject_col, action_col) = (col("subject")?, col("action")?);
        let mut rows = BTreeMap::new();
        for (i, l) in lines.enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            let line = i + 2;
            let f: Vec<&str> = l.split(',').collect();
            let field =
                |c: usize| f.get(c).copied().ok_or_else(|| bad(line, format!("{} fields, too few", f.len())));
            let name = field(name_col)?;
            let index = name
                .strip_prefix("frame_")
                .and_then(|n| n.parse::<u64>().ok())
                .ok_or_else(|| bad(line, format!("name {name:?} is not frame_NNNNNN")))?;
            let trial = match field(trial_col)? {
                "" => None,
                t => Some((
                    t.parse::<u32>().map_err(|_| bad(line, format!("trial {t:?}")))?,
                    field(subject_col)?.to_string(),
                    field(action_col)?.to_string(),
                )),
            };
            let t = field(time_col)?;
            let time_s = t
                .parse::<f64>()
                .ok()
                .filter(|t| t.is_finite())
                .ok_or_else(|| bad(line, format!("time_s {t:?}")))?;
            if rows.insert(index, SetRow { line, trial, time_s }).is_some() {
                return Err(bad(line, format!("{name} listed twice")));
            }
        }
        Ok(RenderedSet { dir: dir.to_path_buf(), rows })
    }

    pub fn len(&self) -> usize {
        self.rows.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Checks that the folder holds every one of `frames`, drawn from this
    /// session (index.csv's rows, the image files there), before a dump is
    /// written from it.
    pub fn check_covers<'a>(
        &self,
        frames: impl IntoIterator<Item = FrameRef<'a>>,
    ) -> Result<(), ImagesError> {
        for f in frames {
            self.row(&f)?;
            for path in self.paths(f.index) {
                if !path.is_file() {
                    return Err(ImagesError::Unreadable { path, message: "missing (not drawn yet?)".into() });
                }
            }
        }
        Ok(())
    }

    fn paths(&self, index: u64) -> [PathBuf; 2] {
        let name = format!("frame_{index:06}");
        [self.dir.join(format!("images/{name}.png")), self.dir.join(format!("depth/{name}.png"))]
    }

    /// The colour (rgb8) and depth (mm) of `frame`, checked against it and
    /// against `camera`'s sizes.
    pub fn images(
        &self,
        frame: &FrameRef<'_>,
        camera: &crate::sim::render::Camera,
    ) -> Result<(Vec<u8>, Vec<u16>), ImagesError> {
        self.row(frame)?;
        let size = |path: &Path, (w, h): (u32, u32), want: (u32, u32)| {
            if (w, h) == want {
                Ok(())
            } else {
                Err(ImagesError::Unreadable {
                    path: path.to_path_buf(),
                    message: format!("{w}x{h}, the camera's is {}x{}", want.0, want.1),
                })
            }
        };
        let [rgb_path, depth_path] = self.paths(frame.index);
        let (w, h, rgb) = read_rgb_png(&rgb_path)?;
        size(&rgb_path, (w, h), (camera.color.width, camera.color.height))?;
        let (w, h, depth) = read_depth_png(&depth_path)?;
        size(&depth_path, (w, h), (camera.depth.width, camera.depth.height))?;
        Ok((rgb, depth))
    }

    /// `frame`'s row of index.csv, which must show the frame's trial at its time.
    fn row(&self, frame: &FrameRef<'_>) -> Result<&SetRow, ImagesError> {
        let name = format!("frame_{:06}", frame.index);
        let index = self.dir.join("index.csv");
        let mismatch = |message: String| ImagesError::Unreadable { path: index.clone(), message };
        let row = self
            .rows
            .get(&frame.index)
            .ok_or_else(|| mismatch(format!("no {name}: the session has it (t = {:.4} s)", frame.t_s)))?;
        let want = frame.trial.map(|t| (t.index, subject_name(&t.subject), t.action.name().to_string()));
        // index.csv keeps 4 decimals.
        if row.trial != want || (row.time_s - frame.t_s).abs() > 6e-5 {
            let show = |t: &Option<(u32, String, String)>| match t {
                Some((i, s, a)) => format!("trial {i} ({s}, {a})"),
                None => "no trial".to_string(),
            };
            return Err(mismatch(format!(
                "line {}: {name} is {} at {:.4} s, the session's is {} at {:.4} s \
                 (drawn from another session's description?)",
                row.line,
                show(&row.trial),
                row.time_s,
                show(&want),
                frame.t_s
            )));
        }
        Ok(row)
    }
}

/// A white grid of equal tiles, `cols` wide and `gap` pixels apart: the
/// canvas of the contact sheets (this one, and `hand_judge`'s).
pub struct Sheet {
    tile: (usize, usize),
    cols: usize,
    gap: usize,
    width: usize,
    rgb: Vec<u8>,
}

impl Sheet {
    /// Room for `tiles` tiles of `tile_w` x `tile_h` pixels.
    pub fn new(tile_w: usize, tile_h: usize, tiles: usize, cols: usize, gap: usize) -> Sheet {
        let cols = cols.max(1);
        let rows = tiles.div_ceil(cols);
        let (width, height) = (cols * (tile_w + gap) + gap, rows * (tile_h + gap) + gap);
        Sheet { tile: (tile_w, tile_h), cols, gap, width, rgb: vec![255u8; width * height * 3] }
    }

    fn origin(&self, n: usize) -> (usize, usize) {
        let (w, h) = self.tile;
        (self.gap + (n % self.cols) * (w + self.gap), self.gap + (n / self.cols) * (h + self.gap))
    }

    /// Tile `n` filled with `rgb`, an image of the tile's size divided by
    /// `scale`, each of its pixels drawn `scale` x `scale`.
    pub fn blit(&mut self, n: usize, rgb: &[u8], scale: usize) {
        let ((w, h), (ox, oy), scale) = (self.tile, self.origin(n), scale.max(1));
        let src_w = w / scale;
        for y in 0..h {
            for x in 0..w {
                let s = ((y / scale) * src_w + x / scale) * 3;
                let d = ((oy + y) * self.width + ox + x) * 3;
                self.rgb[d..d + 3].copy_from_slice(&rgb[s..s + 3]);
            }
        }
    }

    /// Pixel (x, y) of tile `n` in colour `c`; nothing outside the tile.
    pub fn put(&mut self, n: usize, x: i64, y: i64, c: [u8; 3]) {
        let ((w, h), (ox, oy)) = (self.tile, self.origin(n));
        if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
            let d = ((oy + y as usize) * self.width + ox + x as usize) * 3;
            self.rgb[d..d + 3].copy_from_slice(&c);
        }
    }

    /// Width, height and RGB bytes.
    pub fn into_parts(self) -> (u32, u32, Vec<u8>) {
        let height = self.rgb.len() / 3 / self.width;
        (self.width as u32, height as u32, self.rgb)
    }
}

/// A grid of frames with their ground-truth boxes drawn (thumb tips red,
/// finger tips green, the object blue), `cols` wide.
pub fn contact_sheet(frames: &[(Frame, GroundTruth)], cols: usize) -> Option<(u32, u32, Vec<u8>)> {
    let first = frames.first()?;
    let (w, h) = (first.0.camera.color.width, first.0.camera.color.height);
    let mut sheet = Sheet::new(w as usize, h as usize, frames.len(), cols, 4);
    for (n, (frame, gt)) in frames.iter().enumerate() {
        if frame.camera.color.width != w || frame.camera.color.height != h {
            continue;
        }
        sheet.blit(n, &frame.rgb, 1);
        let mut rect = |b: &LabelRegion, c: [u8; 3]| {
            let mut put = |x: u32, y: u32| sheet.put(n, i64::from(x), i64::from(y), c);
            for x in b.xmin..=b.xmax {
                put(x, b.ymin);
                put(x, b.ymax);
            }
            for y in b.ymin..=b.ymax {
                put(b.xmin, y);
                put(b.xmax, y);
            }
        };
        if let Some(b) = &gt.object_box {
            rect(b, [40, 90, 255]);
        }
        for t in &gt.tips {
            if let Some(b) = &t.bbox {
                rect(b, if t.digit == 0 { [255, 30, 30] } else { [30, 230, 30] });
            }
        }
    }
    Some(sheet.into_parts())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::receiver::{Group, Subject};
    use crate::sim::render::scene::ObjectChoice;
    use crate::sim::render::Camera;

    #[test]
    fn in_order_is_the_same_on_any_thread_count() {
        let run = |threads| {
            let mut v = Vec::new();
            in_order(
                50,
                threads,
                |i| i * i,
                |i, x| -> Result<(), ()> {
                    v.push((i, x));
                    Ok(())
                },
            )
            .unwrap();
            v
        };
        assert_eq!(run(1), run(2));
        assert_eq!(run(3), (0..50).map(|i| (i, i * i)).collect::<Vec<_>>());
    }

    #[test]
    fn an_image_set_is_byte_identical_on_one_and_two_threads() {
        let session = Session::new(&Subject::group(Group::Collection)[..1], 1, 0.35, 2).unwrap();
        let mut cam = Camera::default_320x180();
        cam.color = cam.color.scaled(96, 54);
        cam.depth = cam.color.scaled(48, 27);
        let r = Renderer::new(cam, 5, ObjectChoice::PerTrial, 0.35);
        let frames = session_frames(&session, 30.0, 90);
        assert!(frames.len() >= 6);
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        let s1 = write_set(&a, &r, &frames, None, 1, |_| {}, |_, _| {}).unwrap();
        let s2 = write_set(&b, &r, &frames, None, 2, |_| {}, |_, _| {}).unwrap();
        assert_eq!(s1, s2);
        for f in &frames {
            for file in
                [format!("images/frame_{:06}.png", f.index), format!("depth/frame_{:06}.png", f.index)]
            {
                assert_eq!(std::fs::read(a.join(&file)).unwrap(), std::fs::read(b.join(&file)).unwrap());
            }
            // The XML names its own folder; otherwise the same.
            let xml = format!("images/frame_{:06}.xml", f.index);
            let (xa, xb) = (
                std::fs::read_to_string(a.join(&xml)).unwrap(),
                std::fs::read_to_string(b.join(&xml)).unwrap(),
            );
            assert_eq!(
                xa.replace(&*a.display().to_string(), "D"),
                xb.replace(&*b.display().to_string(), "D")
            );
            let voc = Voc::parse(&xa).unwrap();
            assert_eq!((voc.width, voc.height, voc.filename), (96, 54, format!("frame_{:06}.png", f.index)));
        }
        let ia = std::fs::read(a.join("index.csv")).unwrap();
        assert_eq!(ia, std::fs::read(b.join("index.csv")).unwrap());
        assert_eq!(ia.iter().filter(|&&c| c == b'\n').count(), frames.len() + 1);
        // The PNG decodes to what was rendered.
        let decoder = png::Decoder::new(std::fs::File::open(a.join("depth/frame_000090.png")).unwrap());
        let info = decoder.read_info().unwrap().info().clone();
        assert_eq!((info.width, info.height, info.bit_depth), (48, 27, png::BitDepth::Sixteen));
        assert!(matches!(check_out_dir(&a, false), Err(ImagesError::NotEmpty { .. })));
        assert!(check_out_dir(&a, true).is_ok() && check_out_dir(&dir.path().join("new"), false).is_ok());
    }
}
