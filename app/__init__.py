"""The SFCN desktop viewer (PySide6 + pyvistaqt). It only calls `sfcn_core`; `sfcn_core` never imports Qt."""
