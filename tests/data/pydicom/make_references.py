#!/usr/bin/env python3
"""Provenance script for tests/formats_dicom_codecs.rs (run by hand, not by CI; see PROVENANCE.md).

Copies the compressed CT/MR test files of pydicom-data 1.0.0 (MIT) beside this script, writes two
derived files with pydicom (another tool's JPEG stream in a CT header), and records in
references.json the stored pixel values each file must decode to, as the sha256 of the values in
little-endian int32, taken from a source that shares no code with fv:

- the PixelData bytes of an uncompressed file of the same image (the WG04 / pydicom pairs), or
- a C decoder: OpenJPEG (pylibjpeg-openjpeg), Thomas Richter's libjpeg (pylibjpeg-libjpeg),
  libjpeg-turbo (Pillow).

Usage: make_references.py PYDICOM_DATA_DIR PYDICOM_TEST_FILES_DIR   (with pydicom 3.0.2,
pylibjpeg 2.1.0, pylibjpeg-openjpeg 2.6.0, pylibjpeg-libjpeg 2.5.0, pillow 13.0.0, numpy)
"""
import hashlib
import io
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pydicom
from PIL import Image
from pydicom.encaps import encapsulate
from pydicom.uid import JPEGBaseline8Bit

HERE = Path(__file__).resolve().parent
DATA, TESTS = Path(sys.argv[1]), Path(sys.argv[2])
CT = "1.2.840.10008.5.1.4.1.1.2"


def raw_stored(ds):
    """Stored values straight from an uncompressed file's PixelData bytes (no decoder)."""
    dt = {(16, 0): "u2", (16, 1): "i2", (8, 0): "u1"}[(ds.BitsAllocated, ds.PixelRepresentation)]
    order = ">" if ds.file_meta.TransferSyntaxUID == "1.2.840.10008.1.2.2" else "<"
    a = np.frombuffer(ds.PixelData, dtype=order + dt).astype(np.int64)
    n = int(ds.get("NumberOfFrames", 1)) * ds.Rows * ds.Columns
    return a[:n]


def decoded(ds, plugin):
    ds.pixel_array_options(decoding_plugin=plugin)
    return np.asarray(ds.pixel_array, dtype=np.int64)


def digest(values):
    v = np.asarray(values, dtype=np.int64).ravel()
    return hashlib.sha256(v.astype("<i4").tobytes()).hexdigest()


refs = {}


def record(name, values, source, **extra):
    ds = pydicom.dcmread(HERE / name)
    v = np.asarray(values, dtype=np.int64).ravel()
    refs[name] = dict(
        dims=[ds.Columns, ds.Rows, int(ds.get("NumberOfFrames", 1))],
        transfer_syntax=str(ds.file_meta.TransferSyntaxUID),
        sha256_int32_le=digest(v),
        min=int(v.min()),
        max=int(v.max()),
        sum=int(v.sum()),
        rescale=[float(ds.get("RescaleSlope", 1)), float(ds.get("RescaleIntercept", 0))],
        source=source,
        **extra,
    )


def copy(name):
    shutil.copyfile(DATA / name, HERE / name)
    return pydicom.dcmread(HERE / name)


# Enhanced MR, 10 frames of 64x64, 12 of 16 bits: the uncompressed file is the reference
emri = raw_stored(copy("emri_small.dcm"))
record("emri_small.dcm", emri, "its own PixelData bytes (uncompressed, read by numpy)")
for name in ["emri_small_RLE.dcm", "emri_small_jpeg_2k_lossless.dcm", "emri_small_jpeg_ls_lossless.dcm"]:
    copy(name)
    record(name, emri, "PixelData bytes of emri_small.dcm (uncompressed, same image)")

# NEMA WG04 MR2 in lossy JPEG 2000; its reference is WG04's own decompressed file MR2_UNCI.dcm
# (its PixelData bytes). (The lossless MR2_J2KR is left out for its size, 589 kB.)
for comp, unc in [("MR2_J2KI.dcm", "MR2_UNCI.dcm")]:
    copy(comp)
    ref = raw_stored(pydicom.dcmread(DATA / unc))
    ocv = decoded(pydicom.dcmread(HERE / comp), "pylibjpeg").ravel()
    record(comp, ref, f"PixelData bytes of WG04's {unc} (not copied: 2 MB)",
           openjpeg_equals_reference=bool((ocv == ref).all()))

# WG04 CT 693, JPEG 2000 lossless: no uncompressed twin in pydicom-data; OpenJPEG's decode
ds = copy("693_J2KR.dcm")
record("693_J2KR.dcm", decoded(ds, "pylibjpeg"), "OpenJPEG 2.5 (pylibjpeg-openjpeg 2.6.0) decode")

# 8-bit JPEG lossless (process 14 SV1), an ultrasound file relabelled as CT by pydicom; the
# JPEG stream is unchanged. Reference: Thomas Richter's libjpeg (pylibjpeg-libjpeg 2.5.0)
ds = pydicom.dcmread(DATA / "JPGLosslessP14SV1_1s_1f_8b.dcm")
ds.SOPClassUID = CT
ds.file_meta.MediaStorageSOPClassUID = CT
ds.Modality = "CT"
name = "JPGLosslessP14SV1_8b_as_CT.dcm"
ds.save_as(HERE / name, enforce_file_format=True)
ref = decoded(pydicom.dcmread(HERE / name), "pylibjpeg")
record(name, ref, "libjpeg 9 (pylibjpeg-libjpeg 2.5.0) decode; pydicom's test suite: "
       "arr[300,512:520]=26,26,25,22,19,16,14,15", row300=ref[300, 512:520].tolist())

# 8-bit JPEG baseline CT written here: pydicom's CT_small.dcm scaled to 0..255, encoded by Pillow
# (libjpeg-turbo, quality 90) and encapsulated by pydicom. Lossy: decoders may differ by the
# IDCT's rounding, so the reference is libjpeg-turbo's decode, with Richter's libjpeg's beside it.
ds = pydicom.dcmread(TESTS / "CT_small.dcm")
a = ds.pixel_array.astype(np.float64)
u8 = np.round((a - a.min()) / (a.max() - a.min()) * 255).astype(np.uint8)
buf = io.BytesIO()
Image.fromarray(u8, "L").save(buf, "JPEG", quality=90)
ds.PixelData = encapsulate([buf.getvalue()])
ds["PixelData"].VR = "OB"
ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 8, 8, 7, 0
ds.RescaleSlope, ds.RescaleIntercept = 1, 0
ds.file_meta.TransferSyntaxUID = JPEGBaseline8Bit
name = "CT_small_jpeg_baseline_8b.dcm"
ds.save_as(HERE / name, enforce_file_format=True)
turbo = np.asarray(Image.open(io.BytesIO(buf.getvalue())), dtype=np.int64)
richter = decoded(pydicom.dcmread(HERE / name), "pylibjpeg")
(HERE / "CT_small_jpeg_baseline_8b.turbo.u8").write_bytes(turbo.astype(np.uint8).tobytes())
record(name, turbo, "libjpeg-turbo (Pillow 13.0.0) decode, raw in CT_small_jpeg_baseline_8b.turbo.u8",
       libjpeg_max_abs_diff=int(np.abs(richter - turbo).max()),
       libjpeg_pixels_differing=int((richter != turbo).sum()),
       max_abs_diff_to_the_unencoded_image=int(np.abs(turbo - u8).max()))

(HERE / "references.json").write_text(json.dumps(refs, indent=1) + "\n")
for k, v in refs.items():
    print(k, {x: v[x] for x in v if x not in ("sha256_int32_le",)})
