//! Just enough SVG for the report's plots: line charts with a marker, a
//! heat map with counts, a histogram. Hand-written so the report needs no
//! plotting dependency and its bytes depend only on the data.

use std::fmt::Write;

pub const PALETTE: [&str; 7] = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2"];

fn esc(s: &str) -> std::borrow::Cow<'_, str> {
    quick_xml::escape::partial_escape(s)
}

/// A line chart: `series` of (name, points); `marks` are vertical lines at
/// x with a label; y range fixed or from the data.
pub struct LineChart<'a> {
    pub title: &'a str,
    pub width: f64,
    pub height: f64,
    pub x_label: &'a str,
    pub y_range: Option<(f64, f64)>,
    pub series: Vec<(String, Vec<(f64, f64)>)>,
    pub marks: Vec<(f64, String)>,
}

const MARGIN: (f64, f64, f64, f64) = (44.0, 10.0, 22.0, 30.0); // left, right, top, bottom

impl LineChart<'_> {
    pub fn render(&self) -> String {
        let (l, r, t, b) = MARGIN;
        let (pw, ph) = (self.width - l - r, self.height - t - b);
        let xs = self.series.iter().flat_map(|(_, p)| p.iter().map(|q| q.0));
        let (x0, x1) = min_max(xs.chain(self.marks.iter().map(|m| m.0))).unwrap_or((0.0, 1.0));
        let (y0, y1) = self.y_range.unwrap_or_else(|| {
            min_max(self.series.iter().flat_map(|(_, p)| p.iter().map(|q| q.1))).unwrap_or((0.0, 1.0))
        });
        let (y0, y1) = if y1 - y0 < 1e-9 { (y0 - 0.5, y1 + 0.5) } else { (y0, y1) };
        let x1 = if x1 - x0 < 1e-9 { x0 + 1.0 } else { x1 };
        let px = |x: f64| l + (x - x0) / (x1 - x0) * pw;
        let py = |y: f64| t + (1.0 - (y - y0) / (y1 - y0)) * ph;
        let mut s = String::new();
        let _ = write!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="10">"#,
            w = self.width,
            h = self.height
        );
        let _ =
            write!(s, r#"<text x="{l}" y="14" font-size="11" font-weight="bold">{}</text>"#, esc(self.title));
        let _ = write!(
            s,
            r##"<rect x="{l}" y="{t}" width="{pw:.1}" height="{ph:.1}" fill="none" stroke="#999"/>"##
        );
        for (v, y) in [(y0, py(y0)), (y1, py(y1))] {
            let _ = write!(
                s,
                r#"<text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"#,
                l - 3.0,
                y + 3.0,
                tick(v)
            );
        }
        for v in [x0, x1] {
            let _ = write!(
                s,
                r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
                px(v),
                t + ph + 12.0,
                tick(v)
            );
        }
        let _ = write!(
            s,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            l + pw / 2.0,
            t + ph + 24.0,
            esc(self.x_label)
        );
        for (x, label) in &self.marks {
            let _ = write!(
                s,
                r##"<line x1="{x:.1}" y1="{t}" x2="{x:.1}" y2="{y2:.1}" stroke="#000" stroke-dasharray="4 2"/><text x="{tx:.1}" y="{ty:.1}">{}</text>"##,
                esc(label),
                x = px(*x),
                y2 = t + ph,
                tx = px(*x) + 2.0,
                ty = t + 10.0
            );
        }
        for (k, (name, points)) in self.series.iter().enumerate() {
            let colour = PALETTE[k % PALETTE.len()];
            let mut d = String::new();
            for (i, (x, y)) in points.iter().enumerate() {
                let _ =
                    write!(d, "{}{:.1},{:.1}", if i == 0 { "M" } else { " L" }, px(*x), py(y.clamp(y0, y1)));
            }
            let _ = write!(s, r#"<path d="{d}" fill="none" stroke="{colour}" stroke-width="1.2"/>"#);
            let _ = write!(
                s,
                r#"<text x="{:.1}" y="{:.1}" fill="{colour}">{}</text>"#,
                l + 4.0 + (k as f64 % 4.0) * (pw / 4.0),
                t + ph - 4.0 - (k / 4) as f64 * 11.0,
                esc(name)
            );
        }
        s.push_str("</svg>");
        s
    }
}

fn min_max(it: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    it.filter(|v| v.is_finite()).fold(None, |acc, v| match acc {
        None => Some((v, v)),
        Some((a, b)) => Some((a.min(v), b.max(v))),
    })
}

fn tick(v: f64) -> String {
    if v.abs() >= 100.0 || v == v.round() {
        format!("{v:.0}")
    } else {
        format!("{v:.1}")
    }
}

/// A square heat map of counts with row and column labels.
pub fn heat_map(
    title: &str,
    labels: &[&str],
    counts: &[Vec<usize>],
    row_axis: &str,
    col_axis: &str,
) -> String {
    let n = labels.len();
    let cell = 46.0;
    let (l, t) = (70.0, 46.0);
    let (w, h) = (l + cell * n as f64 + 10.0, t + cell * n as f64 + 30.0);
    let max = counts.iter().flatten().copied().max().unwrap_or(1).max(1) as f64;
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="10">"#
    );
    let _ = write!(s, r#"<text x="4" y="14" font-size="11" font-weight="bold">{}</text>"#, esc(title));
    let _ = write!(s, r#"<text x="{l}" y="28">{}</text>"#, esc(col_axis));
    for (i, lab) in labels.iter().enumerate() {
        let _ = write!(
            s,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            l + cell * (i as f64 + 0.5),
            t - 4.0,
            esc(lab)
        );
        let _ = write!(
            s,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"#,
            l - 4.0,
            t + cell * (i as f64 + 0.5) + 3.0,
            esc(lab)
        );
    }
    for (r, row) in counts.iter().enumerate() {
        for (c, &v) in row.iter().enumerate() {
            let a = v as f64 / max;
            let _ = write!(
                s,
                r##"<rect x="{:.1}" y="{:.1}" width="{cell}" height="{cell}" fill="rgb({},{},255)" stroke="#fff"/><text x="{:.1}" y="{:.1}" text-anchor="middle" fill="{}">{v}</text>"##,
                l + cell * c as f64,
                t + cell * r as f64,
                (255.0 * (1.0 - a)) as u8,
                (255.0 * (1.0 - 0.7 * a)) as u8,
                l + cell * (c as f64 + 0.5),
                t + cell * (r as f64 + 0.5) + 3.0,
                if a > 0.5 { "#fff" } else { "#000" }
            );
        }
    }
    let _ = write!(s, r#"<text x="4" y="{:.1}">{}</text>"#, h - 8.0, esc(row_axis));
    s.push_str("</svg>");
    s
}

/// A histogram of `values` in `bins` equal bins over [lo, hi].
pub fn histogram(title: &str, x_label: &str, values: &[f64], lo: f64, hi: f64, bins: usize) -> String {
    let mut counts = vec![0usize; bins.max(1)];
    for &v in values {
        let i = (((v - lo) / (hi - lo)) * bins as f64).floor().clamp(0.0, bins as f64 - 1.0) as usize;
        counts[i] += 1;
    }
    let (w, h) = (420.0, 220.0);
    let (l, r, t, b) = MARGIN;
    let (pw, ph) = (w - l - r, h - t - b);
    let max = counts.iter().copied().max().unwrap_or(1).max(1) as f64;
    let bw = pw / bins as f64;
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="10">"#
    );
    let _ = write!(s, r#"<text x="{l}" y="14" font-size="11" font-weight="bold">{}</text>"#, esc(title));
    for (i, &c) in counts.iter().enumerate() {
        let bh = c as f64 / max * ph;
        let _ = write!(
            s,
            r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{bh:.1}" fill="#1f77b4"/>"##,
            l + bw * i as f64 + 0.5,
            t + ph - bh,
            (bw - 1.0).max(0.5)
        );
    }
    let _ = write!(
        s,
        r##"<rect x="{l}" y="{t}" width="{pw:.1}" height="{ph:.1}" fill="none" stroke="#999"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text><text x="{:.1}" y="{:.1}" text-anchor="end">0</text>"##,
        l - 3.0,
        t + 8.0,
        max as usize,
        l - 3.0,
        t + ph
    );
    if lo < 0.0 && hi > 0.0 {
        // Zero (the action's start) inside the range: mark it.
        let x = l + pw * (-lo / (hi - lo));
        let _ = write!(
            s,
            r##"<line x1="{x:.1}" y1="{t}" x2="{x:.1}" y2="{:.1}" stroke="#b00" stroke-dasharray="3,2"/><text x="{x:.1}" y="{:.1}" text-anchor="middle">0</text>"##,
            t + ph,
            t + ph + 12.0
        );
    }
    for (v, x) in [(lo, l), (hi, l + pw)] {
        let _ =
            write!(s, r#"<text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"#, t + ph + 12.0, tick(v));
    }
    let _ = write!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
        l + pw / 2.0,
        t + ph + 24.0,
        esc(x_label)
    );
    s.push_str("</svg>");
    s
}
