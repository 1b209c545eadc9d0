"""Robot files and rotor data shipped with jtfdi (installed as `jtfdi.robots`)."""
