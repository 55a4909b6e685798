"""Pascal VOC XML as labelImg writes it (and `handover sim images` and
`handover label`): the training pipeline's reader, without torch, so that
interop checks can load labels with the same code the SSD is trained from.
"""

import os
import xml.etree.ElementTree as ET

import numpy as np

CLASSES = ["background", "thumb_tip", "finger_tip", "object"]


def read_voc(xml_path):
    root = ET.parse(xml_path).getroot()
    fname = root.findtext("filename") or ""
    size = root.find("size")
    w = float(size.findtext("width")) if size is not None else 0.0
    h = float(size.findtext("height")) if size is not None else 0.0
    boxes, labels, difficult = [], [], []
    for obj in root.findall("object"):
        name = (obj.findtext("name") or "").strip()
        if name not in CLASSES[1:]:
            continue
        bb = obj.find("bndbox")
        b = [float(bb.findtext(k)) for k in ("xmin", "ymin", "xmax", "ymax")]
        if b[2] <= b[0] or b[3] <= b[1]:
            continue
        boxes.append(b)
        labels.append(CLASSES.index(name))
        difficult.append(int(obj.findtext("difficult") or 0))
    return fname, w, h, np.array(boxes, np.float32).reshape(-1, 4), np.array(labels, np.int64), np.array(difficult, bool)


def find_image(xml_path, fname):
    d = os.path.dirname(xml_path)
    cands = [os.path.join(d, fname)] if fname else []
    stem = os.path.splitext(os.path.basename(xml_path))[0]
    cands += [os.path.join(d, stem + e) for e in (".png", ".jpg", ".jpeg", ".PNG", ".JPG", ".bmp")]
    for c in cands:
        if os.path.isfile(c):
            return c
    return None
