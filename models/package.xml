<?xml version="1.0"?>
<package format="2">
  <name>drake_pns</name>
  <version>0.1.0</version>
  <description>Models for drake_pns: table, puck, box, planar pusher, KUKA LBR iiwa 14 with a pusher, cart-pole.
    Written for this project from published dimensions with primitive geometry.</description>
  <maintainer email="dev@drake-pns.local">drake_pns developers</maintainer>
  <license>BSD-3-Clause</license>
</package>
