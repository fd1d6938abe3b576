<!-- expect: the root element must be <scene> -->
<shape type="rectangle"/>
