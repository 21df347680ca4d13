"""Models: the PPNN models on disk, their compatibility with the data set, and model upload."""

from __future__ import annotations

import streamlit as st

from ppnn.app import cached, discovery, panels, shell, uploads
from ppnn.app.settings import display_path

ctx = shell.page_setup("models", "Models", show=("dataset", "model"))

dmeta = None
if ctx.dataset is not None and ctx.dataset.exists:
    with panels.user_errors(f"data set {ctx.dataset.path.name}"):
        dmeta = cached.dataset_meta(cached.stamp(ctx.dataset.path))

rows = []
for m in discovery.list_models(ctx.settings.model_dirs):
    ok, notes = (True, [])
    if dmeta is not None:
        ok, notes = discovery.model_compatibility(m, energy_MeV=dmeta["energy_MeV"], z_mm=dmeta["z_mm"],
                                                  phantom_name=dmeta["phantom_name"])
    val = (m.meta.get("validation") or {}) if isinstance(m.meta.get("validation"), dict) else {}
    rows.append({
        "model": m.name,
        "energy (MeV)": m.energy_MeV,
        "phantom": m.phantom_name,
        "physics": m.meta.get("physics"),
        "planes": len(m.meta.get("z_mm") or []),
        "val RMSE (mm)": val.get("rmse_mm"),
        "usable on data set": "yes" if ok else "no",
        "notes": "; ".join(notes) or m.error or "",
    })
if rows:
    st.caption(f"Compatibility against data set **{ctx.dataset.label if ctx.dataset else '-'}**"
               + (f" ({dmeta['energy_MeV']:g} MeV, {dmeta['n_planes']} planes)" if dmeta else ""))
    st.dataframe(rows, hide_index=True)
else:
    st.info(f"No model folders in {display_path(ctx.settings.model_dir)}. "
            "Train one on the Train page or upload one below.")

st.subheader("Upload a model")
st.markdown("Two files: the weights `*.safetensors` and the metadata `meta.json` written by "
            "`ppnn train` (weights are never unpickled). The model is validated before it is saved "
            f"under `{display_path(ctx.settings.model_dir)}`; an existing folder is never replaced.")
files = st.file_uploader("Model files", type=["safetensors", "json"], accept_multiple_files=True,
                         key="models_upload_files")
done = st.session_state.setdefault("models_upload_done", {})
if files:
    token = "|".join(sorted(f"{f.file_id}:{f.name}:{f.size}" for f in files))
    if token not in done:
        try:
            big = [f for f in files if f.size > ctx.settings.max_upload_bytes]
            for f in big:
                uploads.check_upload(f.name, f.size, allowed_suffixes=(".safetensors", ".json"),
                                     max_bytes=ctx.settings.max_upload_bytes)
            if len(files) < 2:
                raise uploads.UploadError("model upload: add both files, the *.safetensors weights and meta.json")
            path = uploads.ingest_model([(f.name, f.getvalue()) for f in files], ctx.settings.model_dir,
                                        max_bytes=ctx.settings.max_upload_bytes)
            done[token] = ("ok", path.name)
            st.rerun()  # the table above lists the new model
        except Exception as exc:  # any failure is the upload's fault: a message, never a traceback
            done[token] = ("error", str(exc) if isinstance(exc, ValueError) else f"{type(exc).__name__}: {exc}")
    status, msg = done[token]
    if status == "ok":
        entry = next((m for m in discovery.list_models(ctx.settings.model_dirs) if m.name == msg), None)
        st.success(f"Saved as model {msg}.")
        if entry is not None and dmeta is not None:
            ok, notes = discovery.model_compatibility(entry, energy_MeV=dmeta["energy_MeV"], z_mm=dmeta["z_mm"],
                                                      phantom_name=dmeta["phantom_name"])
            if not ok:
                st.warning("This model does not fit the selected data set and will be refused for it: "
                           + "; ".join(notes))
            elif notes:
                st.warning("Flag: " + "; ".join(notes))
    elif len(files) < 2:
        st.info(msg)
    else:
        st.error(f"Upload refused: {msg}")
