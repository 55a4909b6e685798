//! Pascal VOC annotations, byte for byte as labelImg writes them: the
//! image training sets (`sim::images`) write them, `handover label` writes
//! them for a person to correct, the detector's training reads them. Box
//! coordinates are VOC's 1-based inclusive pixels; `truncated` follows
//! labelImg's rule (the box touches the image border). Read with quick-xml's
//! serde reader (the subset labelImg writes; other elements are ignored).

use std::fmt::Write as _;

use quick_xml::escape::partial_escape as escape;
use serde::Deserialize;

/// One VOC object.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VocObject {
    pub name: String,
    pub truncated: bool,
    pub difficult: bool,
    /// 1-based inclusive pixels: xmin, ymin, xmax, ymax.
    pub bndbox: [u32; 4],
}

/// One VOC annotation (the fields labelImg writes).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Voc {
    pub folder: String,
    pub filename: String,
    pub path: String,
    pub width: u32,
    pub height: u32,
    pub depth: u32,
    pub objects: Vec<VocObject>,
}

/// An annotation that cannot be read, and why.
#[derive(Debug, thiserror::Error)]
#[error("VOC annotation: {0}")]
pub struct VocError(String);

impl Voc {
    /// A box's object from its 0-based inclusive pixel bounds
    /// `[xmin, ymin, xmax, ymax]`, with labelImg's `truncated` rule.
    pub fn object(name: &str, bounds: [u32; 4], width: u32, height: u32) -> VocObject {
        let bndbox = bounds.map(|v| v + 1);
        let truncated = bndbox[3] == height || bndbox[1] == 1 || bndbox[2] == width || bndbox[0] == 1;
        VocObject { name: name.to_string(), truncated, difficult: false, bndbox }
    }

    /// The XML, byte for byte as labelImg's PascalVocWriter saves it: no
    /// declaration, tab indentation, a trailing newline.
    pub fn to_xml(&self) -> String {
        let mut x = String::new();
        let _ = writeln!(x, "<annotation>");
        let _ = writeln!(x, "\t<folder>{}</folder>", escape(&self.folder));
        let _ = writeln!(x, "\t<filename>{}</filename>", escape(&self.filename));
        let _ = writeln!(x, "\t<path>{}</path>", escape(&self.path));
        let _ = writeln!(x, "\t<source>\n\t\t<database>Unknown</database>\n\t</source>");
        let _ = writeln!(
            x,
            "\t<size>\n\t\t<width>{}</width>\n\t\t<height>{}</height>\n\t\t<depth>{}</depth>\n\t</size>",
            self.width, self.height, self.depth
        );
        let _ = writeln!(x, "\t<segmented>0</segmented>");
        for o in &self.objects {
            let [a, b, c, d] = o.bndbox;
            let _ = writeln!(x, "\t<object>");
            let _ = writeln!(x, "\t\t<name>{}</name>", escape(&o.name));
            let _ = writeln!(x, "\t\t<pose>Unspecified</pose>");
            let _ = writeln!(x, "\t\t<truncated>{}</truncated>", u8::from(o.truncated));
            let _ = writeln!(x, "\t\t<difficult>{}</difficult>", u8::from(o.difficult));
            let _ = writeln!(x, "\t\t<bndbox>");
            let _ = writeln!(
                x,
                "\t\t\t<xmin>{a}</xmin>\n\t\t\t<ymin>{b}</ymin>\n\t\t\t<xmax>{c}</xmax>\n\t\t\t<ymax>{d}</ymax>"
            );
            let _ = writeln!(x, "\t\t</bndbox>");
            let _ = writeln!(x, "\t</object>");
        }
        let _ = writeln!(x, "</annotation>");
        x
    }

    /// Reads an annotation back.
    pub fn parse(xml: &str) -> Result<Voc, VocError> {
        let root = xml
            .trim_start()
            .strip_prefix("<annotation")
            .is_some_and(|r| r.starts_with(['>', ' ', '\n', '\t']));
        if !root {
            return Err(VocError("the root element must be <annotation>".into()));
        }
        let doc: Annotation = quick_xml::de::from_str(xml).map_err(|e| VocError(e.to_string()))?;
        let objects = doc
            .object
            .into_iter()
            .map(|o| VocObject {
                name: o.name,
                truncated: o.truncated != 0,
                difficult: o.difficult != 0,
                bndbox: [o.bndbox.xmin, o.bndbox.ymin, o.bndbox.xmax, o.bndbox.ymax],
            })
            .collect();
        let s = doc.size;
        Ok(Voc {
            folder: doc.folder,
            filename: doc.filename,
            path: doc.path,
            width: s.width,
            height: s.height,
            depth: s.depth,
            objects,
        })
    }
}

/// The XML's shape, as quick-xml's serde reader sees it.
#[derive(Deserialize)]
struct Annotation {
    folder: String,
    filename: String,
    path: String,
    size: Size,
    #[serde(default)]
    object: Vec<Object>,
}

#[derive(Deserialize)]
struct Size {
    width: u32,
    height: u32,
    depth: u32,
}

#[derive(Deserialize)]
struct Object {
    name: String,
    truncated: u8,
    difficult: u8,
    bndbox: BndBox,
}

#[derive(Deserialize)]
struct BndBox {
    xmin: u32,
    ymin: u32,
    xmax: u32,
    ymax: u32,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// labelImg's PascalVocWriter output for one box.
    const LABELIMG: &str = "<annotation>\n\t<folder>images</folder>\n\t<filename>a.png</filename>\n\t\
        <path>/data/images/a.png</path>\n\t<source>\n\t\t<database>Unknown</database>\n\t</source>\n\t\
        <size>\n\t\t<width>320</width>\n\t\t<height>180</height>\n\t\t<depth>3</depth>\n\t</size>\n\t\
        <segmented>0</segmented>\n\t<object>\n\t\t<name>thumb_tip</name>\n\t\t<pose>Unspecified</pose>\n\t\t\
        <truncated>0</truncated>\n\t\t<difficult>0</difficult>\n\t\t<bndbox>\n\t\t\t<xmin>10</xmin>\n\t\t\t\
        <ymin>20</ymin>\n\t\t\t<xmax>30</xmax>\n\t\t\t<ymax>40</ymax>\n\t\t</bndbox>\n\t</object>\n\
        </annotation>\n";

    #[test]
    fn voc_matches_labelimg_layout_and_parses_back() {
        let voc = Voc {
            folder: "images".into(),
            filename: "a.png".into(),
            path: "/data/images/a.png".into(),
            width: 320,
            height: 180,
            depth: 3,
            objects: vec![Voc::object("thumb_tip", [9, 19, 29, 39], 320, 180)],
        };
        assert_eq!(voc.to_xml(), LABELIMG);
        assert_eq!(Voc::parse(&voc.to_xml()).unwrap(), voc);
        // labelImg's truncation rule: a box on the border.
        let edge = Voc::object("object", [0, 5, 7, 9], 320, 180);
        assert!(edge.truncated);
        let many = Voc { objects: vec![voc.objects[0].clone(), edge], ..voc.clone() };
        assert_eq!(Voc::parse(&many.to_xml()).unwrap(), many);
        // Text is escaped and read back.
        let odd = Voc { filename: "a<&>b.png".into(), ..voc };
        assert!(odd.to_xml().contains("<filename>a&lt;&amp;&gt;b.png</filename>"));
        assert_eq!(Voc::parse(&odd.to_xml()).unwrap(), odd);
    }

    #[test]
    fn malformed_annotations_are_refused_with_a_reason() {
        assert!(Voc::parse("<annotation></annotation>").is_err(), "fields missing");
        assert!(Voc::parse("<other><folder>x</folder></other>")
            .unwrap_err()
            .to_string()
            .contains("<annotation>"));
        let text = LABELIMG.replace("<xmin>10</xmin>", "<xmin>ten</xmin>");
        assert!(Voc::parse(&text).is_err(), "a coordinate that is not a number");
        let text = LABELIMG.replace("</annotation>", "");
        assert!(Voc::parse(&text).is_err(), "unclosed");
    }
}
