"""PPNN Studio: Streamlit entry point (placeholder until the app issue lands)."""

import streamlit as st

st.set_page_config(page_title="PPNN Studio", layout="wide")
st.title("PPNN Studio")
st.write("Proton path reconstruction for proton CT: MLP vs PPNN.")
