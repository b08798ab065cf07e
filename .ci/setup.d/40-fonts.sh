# DejaVu Sans (Debian's fonts-dejavu-core): the one font `seeswitch eval` labels its PNG plots
# with (plotters' ab_glyph backend reads a TTF file; no system font lookup). Sourced by
# .ci/setup.sh.
apt_install fonts-dejavu-core
