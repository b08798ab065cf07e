# Graphviz's `dot`, which `seeswitch graph --format svg` lays the task graph out with
# (Debian's package; installed only where missing).
apt_install graphviz
