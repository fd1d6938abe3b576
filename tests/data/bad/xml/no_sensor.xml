<!-- expect: no <sensor> -->
<scene version="3.0.0">
<shape type="rectangle"><emitter type="area"/></shape>
</scene>
